"""MC-SAT error against exact enumeration as the sample count grows, and time per posterior.

Prints three tables:

1. max |marginal error| (mean over seeds) on the published check (hard ``a ∨ b``, exact
   ``P(a) = 2/3``) and on a random weighted CNF of 8 variables, for 100, 300, 1000, 3000 samples;
   the same for the classic SampleSAT kernel (``kernel="samplesat"``) to show its bias;
2. on random grounding problems (the tests' 3 forms, 3 objects, with or/not; and paper-sized
   ones, exact from :class:`gal_ppl.inference.exact.ExactStrategy`): total variation of the
   ``z`` marginals and max ``|w|``-marginal error against exact, mean over seeds, for each
   ``jump`` setting (the form-jumping block move off, posterior, prior proposals), with the
   median over problems of max split-R-hat of ``z``;
3. seconds per ``posterior`` call of :class:`gal_ppl.inference.mcsat.MCSATStrategy` at its
   default settings on paper-sized problems (N=10 forms, 20 objects, 12 classifiers, G known);
4. on the coupling families of :mod:`gal_ppl.grounding.families` (``exists``, ``relation``,
   ``mixed``, 6 objects): the per-form Rao-Blackwellised MC-SAT (``proposal=mcsat`` and
   ``prior``) and the single ``(z, w)`` chain (``rao_blackwell=false``) against ``exact``: max
   error of the z / w / r marginals, the estimate of ``log P(G)`` minus the exact one and its
   standard error, the proposal chains' max R-hat, the importance ESS, ``converged``.

    .venv/bin/python benchmarks/mcsat_convergence.py [--seeds 2] [--only coupled]   # ~3 minutes
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch
from _common import cli_parser

from gal_ppl.grounding import GroundingProblem
from gal_ppl.inference.mcsat import MCSATStrategy
from gal_ppl.inference.mcsat.components import enumerate_cnf
from gal_ppl.inference.mcsat.samplesat import MCSATParams, WeightedCNF, mcsat
from gal_ppl.logic import evaluate, parse_lf


def random_cnf(seed: int, v: int = 8) -> WeightedCNF:
    rng = np.random.default_rng(seed)
    lit = lambda k: tuple(int(s) * int(x) for s, x in zip(rng.choice([-1, 1], k),
                                                         rng.choice(np.arange(1, v + 1), k, replace=False)))
    return WeightedCNF.build(v, [lit(3) for _ in range(4)],
                             [(lit(1), float(rng.uniform(0.1, 3))) for _ in range(6)]
                             + [(lit(2), float(rng.uniform(0.1, 2))) for _ in range(4)])


def error_table(seeds: int) -> None:
    cases = {"a∨b": WeightedCNF.build(2, hard=[(1, 2)]), "random8": random_cnf(100)}
    print("samples  kernel      " + "  ".join(f"{k:>9}" for k in cases))
    for kernel in ("metropolis", "samplesat"):
        for n in (100, 300, 1000, 3000):
            errs = []
            for cnf in cases.values():
                states, p = enumerate_cnf(cnf)
                exact = p @ states
                e = [np.abs(mcsat(cnf, MCSATParams(num_samples=n, kernel=kernel,
                                                   steps=20 if kernel == "metropolis" else 10),
                                  rng=s).marginals() - exact).max() for s in range(seeds)]
                errs.append(np.mean(e))
            print(f"{n:7d}  {kernel:10s}  " + "  ".join(f"{e:9.4f}" for e in errs))


def paper_problem(seed: int = 0) -> GroundingProblem:
    colors = ["red", "green", "blue", "yellow", "orange", "purple"]
    shapes = ["cube", "cylinder", "triangle", "arch", "sphere", "brick"]
    g = torch.Generator().manual_seed(seed)
    forms = []
    for i in range(10):
        c, s = colors[i % 6], shapes[(i * 5) % 6]
        forms.append(parse_lf(f"λx.color(x,{c}) ∧ shape(x,{s})" if i % 3 else f"λx.color(x,{c})"))
    objs = [f"o{i}" for i in range(20)]
    logits = 2 * torch.randn(20, 12, generator=g, dtype=torch.float64)
    lp = torch.log_softmax(torch.randn(10, generator=g, dtype=torch.float64), 0)
    prob = GroundingProblem(forms, lp, colors + shapes, logits, objs)
    truth = {(c, o): bool(logits[i, j] > 0) for i, o in enumerate(objs)
             for j, c in enumerate(colors + shapes)}
    return prob.with_target(sorted(evaluate(forms[0], objs, truth)))


def small_problem(seed: int) -> GroundingProblem:
    """The tests' random problems: 3 of 5 forms with and/or/not, 3 objects, 3 classifiers."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_mcsat import random_problem

    return random_problem(seed)


SETTINGS = [("off", "all"), ("posterior", "all"), ("prior", "all"), ("posterior", "forms")]


def grounding_table(seeds: int) -> None:
    from gal_ppl.inference.exact import ExactStrategy

    print("\nerror against exact on grounding problems: z TV / max |w error| (mean over seeds), "
          "median max R-hat(z)")
    for label, make in (("small 3x3x3", small_problem), ("paper 10x20x12", paper_problem)):
        probs = [make(s) for s in range(seeds)]
        exact = [ExactStrategy().posterior(p) for p in probs]
        print(f"{label}: samples " + "  ".join(f"{j + '/' + b:>24}" for j, b in SETTINGS))
        for n in (100, 300, 1000, 3000):
            cells = []
            for jump, block in SETTINGS:
                tv, we, rh = [], [], []
                for s, (p, ex) in enumerate(zip(probs, exact)):
                    post = MCSATStrategy(num_samples=n, exact_components=False, jump=jump,
                                         jump_block=block, seed=s).posterior(p)
                    tv.append(0.5 * float((post.z - ex.z).abs().sum()))
                    we.append(float((post.w - ex.w).abs().max()))
                    rh.append(float(np.nanmax(post.diagnostics["rhat_z"])))
                cells.append(f"{np.mean(tv):.3f}/{np.mean(we):.3f} R{np.median(rh):5.2f}")
            print(f"{'':{len(label) + 1}} {n:7d} " + "  ".join(f"{c:>24}" for c in cells))


def timing(seeds: int) -> None:
    print("\nseconds per posterior, default settings (1000 samples, 32 chains, 200 burn-in, "
          "exact components on), paper-sized problems")
    for jump, block in SETTINGS:
        walls, ess = [], []
        for s in range(seeds):
            prob = paper_problem(s)
            t0 = time.perf_counter()
            post = MCSATStrategy(jump=jump, jump_block=block, seed=s).posterior(prob)
            walls.append(time.perf_counter() - t0)
            ess.append(post.diagnostics["ess_min"])
        d = post.diagnostics
        print(f"jump={jump:9s} block={block:5s}: {np.mean(walls):.2f} s/posterior "
              f"(min {np.min(walls):.2f}), ess_min median {np.median(ess):.0f}, "
              f"{d['num_variables']} vars, {d['num_clauses']} clauses, "
              f"samples={d['samples_total']}")


def coupled_table(seeds: int, objects: int = 6) -> None:
    from gal_ppl.grounding.families import generate_problem
    from gal_ppl.inference.exact import ExactStrategy

    print(f"\ncoupling forms, {objects} objects, mean over {seeds} seeds (max for R-hat): max error "
          "z / w / r vs exact, log P(G) estimate - exact (its s.e.), proposal-chain R-hat, "
          "importance ESS, converged")
    variants = [("rb proposal=mcsat", {}), ("rb proposal=prior", {"proposal": "prior"}),
                ("single (z,w) chain", {"rao_blackwell": False})]
    for family in ("exists", "relation", "mixed"):
        probs = [generate_problem(family, objects, seed=s) for s in range(seeds)]
        exact = [ExactStrategy().posterior(p) for p in probs]
        for n in (300, 1000):
            for label, opts in variants:
                ez, ew, er, dll, se, rh, ess, conv, secs = [], [], [], [], [], [], [], 0, []
                for s, (p, ex) in enumerate(zip(probs, exact)):
                    t0 = time.perf_counter()
                    post = MCSATStrategy(num_samples=n, seed=s, **opts).posterior(p)
                    secs.append(time.perf_counter() - t0)
                    d = post.diagnostics
                    ez.append(float((post.z - ex.z).abs().max()))
                    ew.append(float((post.w - ex.w).abs().max()))
                    if ex.r is not None and post.r is not None:
                        er.append(float((post.r - ex.r).abs().max()))
                    dll.append(float(post.log_likelihood) - float(ex.log_likelihood))
                    se.append(float(d.get("log_likelihood_se", float("nan"))))
                    rh.append(float(d.get("rhat_max", float("nan"))))
                    ess.append(float(d.get("importance_ess_min", float("nan"))))
                    conv += bool(d.get("converged"))
                rcell = f"{np.mean(er):.3f}" if er else "  -  "
                rmax = np.nanmax(rh) if np.isfinite(rh).any() or np.isinf(rh).any() else float("nan")
                print(f"{family:8s} n={n:5d} {label:19s} err {np.mean(ez):.3f}/{np.mean(ew):.3f}/{rcell}  "
                      f"dlogP {np.mean(dll):+.4f} (se {np.mean(se):.4f})  R-hat {rmax:6.2f}  "
                      f"IS-ESS {np.nanmean(ess) if np.isfinite(ess).any() else float('nan'):7.0f}  "
                      f"converged {conv}/{seeds}  {np.mean(secs):.2f} s")


def main(args: argparse.Namespace) -> None:
    torch.set_num_threads(1)
    if args.only in (None, "cnf"):
        error_table(args.seeds)
    if args.only in (None, "grounding"):
        grounding_table(args.seeds)
    if args.only in (None, "timing"):
        timing(args.seeds)
    if args.only in (None, "coupled"):
        coupled_table(args.seeds)


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--only", choices=["cnf", "grounding", "timing", "coupled"], help="one table only")
    main(ap.parse_args())
