"""MC-SAT error against exact enumeration as the sample count grows, and time per sample.

Prints two tables:

1. max |marginal error| (mean over seeds) on the published check (hard ``a ∨ b``, exact
   ``P(a) = 2/3``) and on a random weighted CNF of 8 variables, for 100, 300, 1000, 3000 samples;
   the same for the classic SampleSAT kernel (``kernel="samplesat"``) to show its bias;
2. seconds per kept sample of :class:`gal_ppl.inference.mcsat.MCSATStrategy` on a paper-sized
   problem (N=10 forms, 20 objects, 12 classifiers, G known), components-exact disabled.

    .venv/bin/python benchmarks/mcsat_convergence.py [--seeds 3]
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from gal_ppl.grounding import GroundingProblem
from gal_ppl.inference.components import enumerate_cnf
from gal_ppl.inference.mcsat import MCSATStrategy
from gal_ppl.inference.samplesat import MCSATParams, WeightedCNF, mcsat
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


def timing() -> None:
    prob = paper_problem()
    for n in (320, 1000):
        strat = MCSATStrategy(num_samples=n, exact_components=False)
        t0 = time.perf_counter()
        post = strat.posterior(prob)
        wall = time.perf_counter() - t0
        d = post.diagnostics
        print(f"paper-sized (N=10, |O|=20, K=12; {d['num_variables']} vars, {d['num_clauses']} "
              f"clauses) samples={d['samples_total']}: {wall:.2f} s, "
              f"{1e3 * wall / d['samples_total']:.2f} ms/sample, ess_min={d['ess_min']:.0f}, "
              f"acceptance={d['acceptance']:.2f}")


def main(args: argparse.Namespace) -> None:
    torch.set_num_threads(1)
    error_table(args.seeds)
    timing()


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    main(ap.parse_args())
