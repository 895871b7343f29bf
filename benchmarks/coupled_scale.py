"""Scale of inference for forms that couple objects: exact, MC-SAT and ProbLog side by side.

For a beam of one form, ``λx.∃y.left_of(x,y) ∧ color(y,red)`` (``--family relation``) or
``λx.color(x,red) ∧ ∃y.shape(y,cube)`` (``--family exists``), on generated problems of
5, 10, 14, 16, 20, 50 objects (:mod:`gal_ppl.grounding.families`, G drawn from the model):

- exact: ``gal_ppl.inference.exact`` posterior time, or "infeasible" with its cost estimate;
- MC-SAT (``proposal=prior``, Rao-Blackwellised): the smallest ``likelihood_samples`` in
  500, 1000, 2000, ... whose max marginal error (z and w) against the reference is <= 0.02,
  and its time; the reference is exact, or a run with 200,000 samples where exact refuses;
- ProbLog 2.3 (``pip install problog``; benchmark-only): the same query with every object's
  ``sel`` observed as G, ``query(red(o))`` for the w marginals, with a time limit; its answers
  cross-check exact.

Run: ``.venv/bin/python benchmarks/coupled_scale.py [--sizes 5 10 14] [--problog-limit 120]``
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import time

import torch

FORMS = {"relation": "λx.∃y.left_of(x,y) ∧ color(y,red)",
         "exists": "λx.color(x,red) ∧ ∃y.shape(y,cube)"}


def _problog_program(problem, family):
    import math

    p = torch.sigmoid(problem.logits).tolist()
    lines = []
    ids = problem.object_ids
    for o, oid in enumerate(ids):
        for k, c in enumerate(problem.classifiers):
            lines.append(f"{p[o][k]:.17g}::{c}({oid}).")
    if family == "relation":
        pr = torch.sigmoid(problem.relation_logits).tolist()
        for a, x in enumerate(ids):
            for b, y in enumerate(ids):
                if a != b:
                    lines.append(f"{pr[a][b][0]:.17g}::left_of({x},{y}).")
        lines.append("sel(X) :- left_of(X,Y), red(Y).")
    else:
        lines.append("somecube :- cube(Y).")
        lines.append("sel(X) :- red(X), somecube.")
    for oid, t in zip(ids, problem.target.tolist()):
        lines.append(f"evidence(sel({oid}), {'true' if t else 'false'}).")
    for oid in ids:
        lines.append(f"query(red({oid})).")
    del math
    return "\n".join(lines)


def _problog_worker(text, q):
    from problog import get_evaluatable
    from problog.program import PrologString

    t0 = time.perf_counter()
    res = get_evaluatable().create_from(PrologString(text)).evaluate()
    q.put((time.perf_counter() - t0, {str(k): float(v) for k, v in res.items()}))


def problog_run(problem, family, limit):
    q = mp.Queue()
    proc = mp.Process(target=_problog_worker, args=(_problog_program(problem, family), q))
    proc.start()
    proc.join(limit)
    if proc.is_alive():
        proc.terminate()
        proc.join()
        return None, None
    return q.get() if not q.empty() else (None, None)


def main(args):
    torch.set_num_threads(1)
    from gal_ppl.grounding.families import generate_problem
    from gal_ppl.inference import UnsupportedProblem, get_strategy

    print(f"{'family':8s} {'|O|':>4s} {'exact s':>10s} {'cost':>9s} {'mcsat s':>8s} {'samples':>8s} "
          f"{'err':>6s} {'problog s':>10s} {'pl-exact':>9s} {'speedup':>8s}")
    for family in args.families:
        for m in args.sizes:
            prob = generate_problem("custom", m, seed=args.seed, forms=[FORMS[family]])
            exact = get_strategy("exact")
            cost = exact.cost(prob)
            t0 = time.perf_counter()
            try:
                ref = exact.posterior(prob)
                t_exact = time.perf_counter() - t0
                ref_name = "exact"
            except UnsupportedProblem:
                t_exact = None
                ref = get_strategy("mcsat:proposal=prior,likelihood_samples=200000,seed=99").posterior(prob)
                ref_name = "mcsat-200k"
            t_mc, n_mc, err = None, None, None
            for n in (500, 1000, 2000, 4000, 8000, 16000, 32000):
                s = get_strategy(f"mcsat:proposal=prior,likelihood_samples={n},seed=1")
                t0 = time.perf_counter()
                post = s.posterior(prob)
                dt = time.perf_counter() - t0
                e = max(float((post.z - ref.z).abs().max()), float((post.w - ref.w).abs().max()))
                if e <= 0.02:
                    t_mc, n_mc, err = dt, n, e
                    break
            t_pl, pl = (None, None)
            if m <= args.problog_max:
                t_pl, pl = problog_run(prob, family, args.problog_limit)
            agree = "-"
            if pl and t_exact is not None:
                col = prob.classifiers.index("red")
                agree = f"{max(abs(pl[f'red({o})'] - float(ref.w[i, col])) for i, o in enumerate(prob.object_ids)):.1e}"
            speed = f"{t_pl / t_exact:.0f}x" if t_pl and t_exact else "-"
            print(f"{family:8s} {m:4d} {('%.4f' % t_exact) if t_exact is not None else 'infeasible':>10s} "
                  f"{cost:9.2e} {('%.3f' % t_mc) if t_mc else '>32k':>8s} {n_mc or '-':>8} "
                  f"{('%.3f' % err) if err is not None else '-':>6s} "
                  f"{('%.2f' % t_pl) if t_pl else ('timeout' if m <= args.problog_max else 'skipped'):>10s} "
                  f"{agree:>9s} {speed:>8s}   (reference {ref_name})", flush=True)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--families", nargs="+", default=["exists", "relation"], choices=sorted(FORMS))
    ap.add_argument("--sizes", nargs="+", type=int, default=[5, 10, 14, 16, 20, 50])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--problog-limit", type=float, default=150.0, help="seconds per ProbLog run")
    ap.add_argument("--problog-max", type=int, default=16, help="largest |O| given to ProbLog")
    main(ap.parse_args())
