"""MC-SAT at 20, 50 and 100 objects against an independent exact answer (issue 22, item 5).

The query is ``λx.∃y.left_of(x,y) ∧ color(y,red)`` on a scene from
:func:`gal_ppl.grounding.families.generate_problem` (``"custom"``, seed ``--seed``) with a
pointed-at set ``G`` of ``--pointed`` objects (``o0, o1, ...``). The reference is this file's
own inclusion-exclusion over ``G`` (docs/mcsat.md), written here independently of the exact
strategy and evaluated with mpmath at 40 digits:

    P(G) = Σ_{S ⊆ G} (-1)^{|S|} Π_y F_y(S),   F_y(S) = (1 - r_y) + r_y Π_{x ∈ S ∪ (O∖G)} (1 - l_xy)
    P(red_y, G) = Σ_{S ⊆ G} (-1)^{|S|} Π_y F_y(S) · r_y Π_{x ∈ S ∪ (O∖G)} (1 - l_xy) / F_y(S)

(``r_y = P(red(y))``, ``l_xy = P(left_of(x, y))``, ``l_yy = 0``). For every MC-SAT variant and a
ladder of sample sizes it prints the wall and process CPU time, ``log P̂(G)`` against the exact one, the largest
error of the ``red`` marginals, ``converged`` and the time at which the error first reaches
``<= 0.02`` ("time to 0.02"; a ladder's error is not monotone in the draws, so also the first
size from which every larger one stays ``<= 0.02``). The variants: the default (``lifted=true``:
a safe form is the exact sum inside MC-SAT), the sampler alone (``lifted=false``, its own
rounds), and one round at a ladder of ``likelihood_samples`` for ``proposal=auto`` (with the
witness proposal), ``auto`` with ``witness=false`` (last round's mixture), ``prior`` and
``mcsat``. Also the case "every object in G" (no small expansion: only ``log P̂ <= 0`` is
checked, the exact value is not computed).

    .venv/bin/python benchmarks/mcsat_scale.py                    # 20, 50, 100 objects
    .venv/bin/python benchmarks/mcsat_scale.py --objects 50 --pointed 2
    .venv/bin/python benchmarks/mcsat_scale.py --beams 0:90      # the honesty check's beams, counted
"""

from __future__ import annotations

import itertools
import time

import numpy as np
import torch
from _common import add_seed, cli_parser, load

FORM = "λx.∃y.left_of(x,y) ∧ color(y,red)"


def reference(problem, digits: int = 80):
    """``(log P(G), P(red_y | G) (|O|,))`` by inclusion-exclusion over ``G`` (module docstring)."""
    import mpmath

    mpmath.mp.dps = digits
    m = problem.num_objects
    r = [mpmath.mpf(1) / (1 + mpmath.exp(-mpmath.mpf(float(v)))) for v in problem.logits[:, 0].tolist()]
    rl = problem.relation_logits[:, :, 0].tolist()
    one_minus_l = [[mpmath.mpf(1) if x == y else 1 - 1 / (1 + mpmath.exp(-mpmath.mpf(rl[x][y])))
                    for y in range(m)] for x in range(m)]
    g = [i for i, t in enumerate(problem.target.tolist()) if t]
    rest = [i for i in range(m) if i not in g]
    total = mpmath.mpf(0)
    red = [mpmath.mpf(0)] * m
    for k in range(len(g) + 1):
        for S in itertools.combinations(g, k):
            T = list(S) + rest
            none = [mpmath.fprod(one_minus_l[x][y] for x in T) for y in range(m)]
            F = [(1 - r[y]) + r[y] * none[y] for y in range(m)]
            prod = mpmath.fprod(F)
            sign = -1 if k % 2 else 1
            total += sign * prod
            for y in range(m):
                red[y] += sign * prod * r[y] * none[y] / F[y]
    return float(mpmath.log(total)), np.array([float(v / total) for v in red])


def scene(m: int, pointed: int | None, seed: int):
    from gal_ppl.grounding import GroundingProblem
    from gal_ppl.grounding.families import generate_problem

    p = generate_problem("custom", m, seed=seed, forms=[FORM])
    target = torch.ones(m, dtype=torch.bool) if pointed is None else torch.arange(m) < pointed
    return GroundingProblem(p.logical_forms, p.log_prior, p.classifiers, p.logits, p.object_ids, target,
                            relations=p.relations, relation_logits=p.relation_logits)


VARIANTS = [   # (label, spec template, ladder of likelihood_samples)
    ("exact:method=lifted", "exact:method=lifted", [None]),      # the baseline, same run
    ("mcsat (default)", "mcsat:seed={seed}", [None]),            # lifted=true: safe forms exact
    ("mcsat lifted=false", "mcsat:lifted=false,seed={seed}", [None]),   # the sampler alone, its rounds
    ("mcsat proposal=auto", "mcsat:lifted=false,likelihood_samples={n},max_rounds=1,seed={seed}",
     [250, 500, 1000, 2000, 4000, 16000]),                       # with the witness proposal
    ("mcsat auto witness=false", "mcsat:lifted=false,witness=false,likelihood_samples={n},max_rounds=1,"
                                 "seed={seed}", [250, 1000, 4000, 16000]),   # last round's mixture
    ("mcsat proposal=prior", "mcsat:lifted=false,proposal=prior,likelihood_samples={n},max_rounds=1,seed={seed}",
     [250, 1000, 4000, 16000]),
    ("mcsat proposal=mcsat", "mcsat:lifted=false,proposal=mcsat,num_samples=200,likelihood_samples={n},"
                             "max_rounds=1,seed={seed}", [1000]),
]


def run(m: int, pointed: int | None, seed: int, budget: float) -> None:
    from gal_ppl.inference import UnsupportedProblem, get_strategy

    p = scene(m, pointed, seed)
    if pointed is not None:
        t0 = time.perf_counter()
        ll_ref, red_ref = reference(p)
        print(f"\n{m} objects, |G| = {pointed}: exact log P(G) = {ll_ref:.6f} "
              f"(inclusion-exclusion, mpmath 40 digits, {time.perf_counter() - t0:.2f} s)")
    else:
        ll_ref, red_ref = None, None
        print(f"\n{m} objects, every object in G (no exact value; log P(G) <= 0 is checked)")
    print(f"  ({load()})")
    print(f"  {'variant':24s} {'n x rnd':>7s} {'seconds':>8s} {'cpu s':>7s} {'log P̂(G)':>10s} {'s.e.':>7s} "
          f"{'err log P':>9s} {'w err max':>9s} {'conv':>5s}")
    for label, spec, ladder in VARIANTS:
        reached = None
        errs = []       # (n, w error, wall, cpu) along the ladder
        for n in ladder:
            if label.endswith("mcsat") and m > 20:
                print(f"  {label:24s} {'-':>7s}  skipped: MC-SAT chains over {m} objects take minutes "
                      f"(issue 22 measured 525 s at 50)")
                break
            s = get_strategy(spec.format(n=n, seed=seed))
            t0, c0 = time.perf_counter(), time.process_time()
            try:
                post = s.posterior(p)
            except UnsupportedProblem as exc:      # exact where |G| is large: a row saying so
                print(f"  {label:24s} {'-':>7s}  refused: {str(exc)[:160]}")
                break
            dt, dc = time.perf_counter() - t0, time.process_time() - c0
            d = post.diagnostics
            ll = float(post.log_likelihood)
            err_ll = "-" if ll_ref is None else f"{ll - ll_ref:9.4f}"
            err_w = "-" if red_ref is None else float(np.abs(post.w[:, 0].numpy() - red_ref).max())
            if isinstance(err_w, float) and err_w <= 0.02 and reached is None:
                reached = (dt, dc)
            if isinstance(err_w, float):
                errs.append((n, err_w, dt, dc))
            conv = str(d.get("converged", "exact"))
            if d.get("converged") and red_ref is not None:    # the promise of docs/mcsat.md, on w and log P
                e = np.abs(post.w[:, 0].numpy() - red_ref)
                kept = (bool(((e <= 0.05) & (e <= 4 * d["w_se"][:, 0] + 1e-9)).all())
                        and abs(ll - ll_ref) <= 4 * d["log_likelihood_se"] + 1e-9)
                conv = "True (kept)" if kept else "True (FALSE CLAIM)"
            if "rounds" not in d:       # the exact baseline
                print(f"  {label:24s} {'-':>7s} {dt:8.3f} {dc:7.3f} {ll:10.4f} {'0':>7s} {err_ll:>9s} "
                      f"{err_w if isinstance(err_w, str) else f'{err_w:9.4f}':>9s}  exact ({d.get('method')})")
                continue
            n_used = f"{n if n else d['likelihood_samples']}x{int(np.max(d['rounds']))}"
            print(f"  {label:24s} {n_used:>7s} {dt:8.3f} {dc:7.3f} {ll:10.4f} {d['log_likelihood_se']:7.3g} "
                  f"{err_ll:>9s} {err_w if isinstance(err_w, str) else f'{err_w:9.4f}':>9s} "
                  f"{conv:>5s}" + ("" if ll <= 0 else "  LOG P > 0"))
            if dt > budget:
                break
        if red_ref is not None and (not label.endswith("mcsat") or m <= 20):
            stays = next((e for k, e in enumerate(errs) if all(x[1] <= 0.02 for x in errs[k:])), None)
            print(f"  {'':24s} time to w error <= 0.02: "
                  + ("not reached" if reached is None else f"{reached[0]:.3f} s wall, {reached[1]:.3f} s CPU")
                  + ("" if stays is None or len(errs) < 2 else
                     f"; <= 0.02 at every larger size of the ladder from {stays[0]} draws "
                     f"({stays[2]:.3f} s wall, {stays[3]:.3f} s CPU)"))


def beams(first: int, count: int, spec: str) -> None:
    """The honesty check of tests/test_mcsat_honest.py, counted: how many beams converge, how
    many claims are false, the largest error among the converged ones."""
    import sys
    from pathlib import Path

    from gal_ppl.inference import get_strategy

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from honest_beams import beam, oracle
    from test_mcsat_honest import promise_kept

    conv = false = 0
    worst, t_all = 0.0, 0.0
    for seed in range(first, first + count):
        p, sides = beam(seed)
        ll, pz, pw, pr = oracle(p, sides)
        t0 = time.perf_counter()
        sep = "," if ":" in spec else ":"
        post = get_strategy(f"{spec}{sep}seed={seed}").posterior(p)
        t_all += time.perf_counter() - t0
        if post.diagnostics["converged"]:
            conv += 1
            ok, why = promise_kept(post, ll, pz, pw, pr)
            false += not ok
            if not ok:
                print(f"  beam {seed}: FALSE CLAIM: {why}")
            errs = [np.abs(post.z.numpy() - pz).max(), np.abs(post.w.numpy() - pw).max(),
                    np.abs(post.r.numpy() - pr).max() if pr is not None else 0.0]
            worst = max(worst, float(max(errs)))
    print(f"{spec} on beams {first}..{first + count - 1}: converged {conv}/{count}, false claims {false}, "
          f"largest error among converged {worst:.4f}, mean {t_all / count:.2f} s per beam")


def main() -> None:
    torch.set_num_threads(1)
    ap = cli_parser(__doc__)
    ap.add_argument("--objects", type=int, nargs="+", default=[20, 50, 100])
    ap.add_argument("--pointed", type=int, nargs="+", default=[2],
                    help="|G| values (the first objects); 0 means every object")
    add_seed(ap)
    ap.add_argument("--budget", type=float, default=60.0, help="stop a ladder after a run this long (s)")
    ap.add_argument("--beams", metavar="FIRST:COUNT", help="count the honesty check on these beams instead")
    ap.add_argument("--spec", default="mcsat", help="the strategy for --beams")
    args = ap.parse_args()
    if args.beams:
        first, count = (int(v) for v in args.beams.split(":"))
        beams(first, count, args.spec)
        return
    for m in args.objects:
        for k in args.pointed:
            run(m, None if k == 0 else k, args.seed, args.budget)


if __name__ == "__main__":
    main()
