"""The compiled evaluator (gal_ppl/logic/compiled.py) against the interpreter it replaced, side by
side in one process: CPU seconds of ``evaluate`` and ``interpret`` on four counting forms
(superlative, "other", coordination with a count, "between") over ``--worlds`` random worlds of
six objects, alternating, and a check that they select the same sets.

```bash
.venv/bin/python benchmarks/logic_compiled_speed.py --worlds 300   # about 2 s, long
```
"""

from __future__ import annotations

import random
import time

from _common import add_seed, cli_parser, load

from gal_ppl.logic import evaluate, parse_lf
from gal_ppl.logic.evaluate import interpret

FORMS = ("λx.color(x,red) ∧ ¬∃y.(color(y,red) ∧ left_of(y,x))",
         "λx.shape(x,cube) ∧ ∃y.(color(y,blue) ∧ neq(x,y) ∧ left_of(x,y))",
         "λx.(color(x,red) ∨ shape(x,cube)) ∧ count(λy.color(y,red),2)",
         "λx.∃y.∃z.(left_of(y,x) ∧ left_of(x,z) ∧ color(y,red) ∧ color(z,blue))")


def main() -> None:
    ap = cli_parser(__doc__)
    ap.add_argument("--worlds", type=int, default=300)
    add_seed(ap)
    args = ap.parse_args()
    objs = [f"s{i}" for i in range(6)]
    rng = random.Random(args.seed)
    worlds = []
    for _ in range(args.worlds):
        t = {(c, o): rng.random() < 0.5 for c in ("red", "blue", "cube") for o in objs}
        t.update({("left_of", a, b): rng.random() < 0.5 for a in objs for b in objs})
        worlds.append(t)
    zs = [parse_lf(f) for f in FORMS]
    out = {}
    for name, fn in (("interpreter", interpret), ("compiled", evaluate)) * 2:
        t0 = time.process_time()
        sets = [fn(z, objs, w) for z in zs for w in worlds]
        out.setdefault(name, []).append(time.process_time() - t0)
        out.setdefault(name + " sets", sets)
    if out["interpreter sets"] != out["compiled sets"]:
        raise SystemExit("the compiled evaluator selected another set than the interpreter")
    print(f"interpreter CPU s {out['interpreter'][0]:.3f} {out['interpreter'][1]:.3f}; "
          f"compiled {out['compiled'][0]:.3f} {out['compiled'][1]:.3f} ({load()})")


if __name__ == "__main__":
    main()
