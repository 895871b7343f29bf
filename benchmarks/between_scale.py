"""The exact plan for "between" (gal_ppl/grounding/lifted_between.py) at 6, 10 and 20 objects.

For "the brick between the brick and the purple one" (the parser's form, ``A`` and ``U`` sharing a
classifier) over scenes with toys-like confident classifier outputs
(:func:`gal_ppl.grounding.families.confident_problem`, ``G`` drawn from the model), per size and
seed: ``|G|``, conditioning's cost (what the planner priced before: it refused), the between
plan's cost (terms x |O|^2), and the CPU time of ``ExactStrategy.posterior`` (log P(G), every
marginal by one backward pass): the first call and a second one (the terms' structure cached),
or the refusal with its message. ``--mcsat`` also times the default MC-SAT on the same problem
and prints its largest classifier-marginal error against the exact answer (slow).

    python benchmarks/between_scale.py --sizes 6,10,20 --seeds 3
"""

from __future__ import annotations

import time

import torch
from _common import cli_parser

from gal_ppl.grounding.coupled_plan import plan_beam
from gal_ppl.grounding.families import confident_problem
from gal_ppl.inference import UnsupportedProblem, get_strategy

FORM = ("λx.shape(x,brick) ∧ ∃y.∃z.(shape(y,brick) ∨ color(y,purple)) ∧ (shape(z,brick) ∨ color(z,purple)) "
        "∧ left_of(y,x) ∧ left_of(x,z)")


def main(argv=None) -> None:
    ap = cli_parser(__doc__)
    ap.add_argument("--sizes", default="6,10,20")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--mcsat", action="store_true", help="also time the default MC-SAT (slow)")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    exact = get_strategy("exact")
    print("objects seed |G|  conditioning cost  between cost  first CPU s  cached CPU s  log P(G)")
    for m in (int(s) for s in args.sizes.split(",")):
        for seed in range(args.seeds):
            p = confident_problem(FORM, m, seed, ["brick", "purple"], ["left_of"])
            g = int(p.target.sum())
            ccost = plan_beam(p)[0].cost(m)
            plan = exact.form_plans(p)[0]
            row = f"{m:7d} {seed:4d} {g:3d}  {ccost:17.3g}  {plan.cost:12.3g}"
            try:
                t0 = time.process_time()
                post = exact.posterior(p)
                t1 = time.process_time()
                exact.posterior(p)
                t2 = time.process_time()
            except UnsupportedProblem as exc:
                print(f"{row}  refused: {exc}")
                continue
            print(f"{row}  {t1 - t0:11.3f}  {t2 - t1:12.3f}  {float(post.log_likelihood):9.4f}"
                  f"  [{post.diagnostics['method']}]")
            if args.mcsat:
                t0 = time.process_time()
                mc = get_strategy("mcsat").posterior(p)
                err = float((mc.w - post.w).abs().max())
                print(f"{'':13s} mcsat (default): {time.process_time() - t0:.2f} s CPU, max |w - exact| {err:.3g}, "
                      f"log P(G) {float(mc.log_likelihood):.4f}")


if __name__ == "__main__":
    main()
