"""The cost of the ∃'s accurate true side in conditioning (gal_ppl/grounding/coupled_eval.py).

``P(∃y.ψ)`` is the first-witness sum ``Σ_y p_y Π_{y'<y} n_y'`` (one cumulative product) instead
of ``1 - Π_y n_y``. This times ``form_log_likelihood`` + backward for
``λx.∃y.left_of(x,y) ∧ color(y,red)`` at 10, 14 and 16 objects (CPU time, median of
``--repeats``), interleaved with a baseline copy of the module from an older commit:

    git show c354a60:gal_ppl/grounding/coupled_eval.py > /tmp/old_coupled_eval.py
    python benchmarks/exists_true_side.py --baseline /tmp/old_coupled_eval.py

and prints new/old per size (and the two log-likelihoods, which agree where both are finite).
"""

from __future__ import annotations

import importlib.util
import statistics
import time

import torch
from _common import cli_parser

from gal_ppl.grounding import coupled_eval
from gal_ppl.grounding.coupled_plan import plan_form
from gal_ppl.grounding.families import generate_problem

FORM = "λx.∃y.left_of(x,y) ∧ color(y,red)"


def _time(mod, plan, p, repeats):
    out, val = [], None
    for _ in range(repeats):
        lg = p.logits.clone().requires_grad_(True)
        rl = p.relation_logits.clone().requires_grad_(True)
        t0 = time.process_time()
        v = mod.form_log_likelihood(plan, lg, rl, p.object_ids, p.classifiers, p.relations, p.target, float("inf"))
        v.backward()
        out.append(time.process_time() - t0)
        val = float(v.detach())
    return statistics.median(out), val


def main(argv=None) -> None:
    ap = cli_parser(__doc__)
    ap.add_argument("--baseline", help="an older coupled_eval.py to time beside the current one")
    ap.add_argument("--sizes", default="10,14,16")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    old = None
    if args.baseline:
        spec = importlib.util.spec_from_file_location("old_coupled_eval", args.baseline)
        assert spec is not None and spec.loader is not None
        old = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(old)
    print("objects  new CPU s  old CPU s  new/old  log P new  log P old")
    for m in (int(s) for s in args.sizes.split(",")):
        p = generate_problem("custom", m, seed=0, forms=[FORM])
        plan = plan_form(p.logical_forms[0], tuple(p.classifiers), tuple(p.relations))
        rows = []
        for _ in range(2):                      # interleaved: new, old, new, old
            rows.append(("new", *_time(coupled_eval, plan, p, args.repeats)))
            if old is not None:
                rows.append(("old", *_time(old, plan, p, args.repeats)))
        tn = statistics.median(t for k, t, _ in rows if k == "new")
        vn = next(v for k, _, v in rows if k == "new")
        if old is None:
            print(f"{m:7d}  {tn:9.4f}")
            continue
        to = statistics.median(t for k, t, _ in rows if k == "old")
        vo = next(v for k, _, v in rows if k == "old")
        print(f"{m:7d}  {tn:9.4f}  {to:9.4f}  {tn / to:7.2f}  {vn:9.4f}  {vo:9.4f}")


if __name__ == "__main__":
    main()
