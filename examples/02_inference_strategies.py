"""One grounding problem under three inference strategies: enum, exact and MC-SAT.

Every strategy answers the same questions about the joint model (Matuszek et al. 2012, eq. 1)::

    P(G | x, O) = Σ_z Σ_w  P(z | x) · P(w | O) · P(G | z, w)

- the log-likelihood ``log P(G | x, O)`` of the pointed-at set ``G``;
- the posterior over the parser's beam, ``P(z | x, O, G) ∝ P(z | x) P(G | z, O)``, and the
  classifier marginals ``P(w_oc = 1 | x, O, G)`` (the E-step of online EM).

They compute them differently:

- ``enum``: the Pyro story (``gal_ppl.models.JointStory``: ``z`` and every ``w_oc`` an
  enumerated site) under ``TraceEnum_ELBO``; ``-differentiable_loss`` is exactly
  ``-log P(G|x,O)`` and ``compute_marginals`` the exact posteriors. The reference.
- ``exact``: the closed form for forms ``λx.φ(x)`` that factorise over objects; for a
  conjunction with classifier set ``S_z``::

      log P(G | z, O) = Σ_{o∈G} Σ_{c∈S_z} log p_oc + Σ_{o∉G} log(1 − Π_{c∈S_z} p_oc)

  and ``P(w_oc = 1 | x,O,G) = p_oc + ∂ log P(G|x,O) / ∂ l_oc`` (Fisher's identity).
- ``mcsat``: MC-SAT (Poon & Domingos 2006) on the weighted CNF of the problem; marginals are
  sample frequencies, so their error falls like ``1/sqrt(ESS)``.

The script builds one problem from a bootstrapped model and a test example (or ``--model``),
prints the three answers and their times, then runs MC-SAT with more and more samples and
plots the largest marginal error against the exact answer (``OUT/mcsat_error.png``).

Part two leaves the paper's forms for **forms that couple objects** (the ``mixed`` family of
:mod:`gal_ppl.grounding.families`: ``λx.∃y.left_of(x,y) ∧ color(y,red)``, a closed ``∃``, unary
forms in one beam). There the selection of one object reads the atoms of every other, and:

- ``exact`` conditions on the shared atoms (``2^g`` rows, docs/inference.md);
- ``enum:story=relational`` is the Pyro story :class:`gal_ppl.models.RelationalStory` (every
  atom a site, ``∃`` an OR-chain) under ``TraceEnum_ELBO``: exact too, and slower;
- ``mcsat`` runs one chain per form with ``z`` Rao-Blackwellised and ``P(G|z)`` from an
  importance sampler with a standard error (``proposal=mcsat``: the chains' marginals as the
  proposal, ``proposal=prior``: no chains at all); ``rao_blackwell=false`` is the old single
  chain over ``(z, w)``, shown to fail: its error stays near 0.5 and its R-hat says so.

The comparison is :func:`gal_ppl.experiments.compare.compare_strategies`, the API behind
``gal compare``; the script prints the equivalent command line and plots error against time
per strategy (``OUT/coupled_compare.png``). See docs/mcsat.md for which number comes from which
estimator.

Run::

    .venv/bin/python examples/02_inference_strategies.py                # ~1-2 min
    .venv/bin/python examples/02_inference_strategies.py --smoke-test
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

INITIAL = ["yellow", "orange", "purple", "cylinder", "sphere", "brick"]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="gal-inference", help="output folder (default ./gal-inference)")
    p.add_argument("--data", default=None, help="dataset folder (default: generate OUT/data)")
    p.add_argument("--model", default=None, help="a trained model folder (default: bootstrap one)")
    p.add_argument("--scenes", type=int, default=12, help="scenes to generate without --data")
    p.add_argument("--samples", default="30,100,300,1000,3000",
                   help="MC-SAT sample counts for the error curve (comma-separated)")
    p.add_argument("--seeds", type=int, default=3, help="MC-SAT seeds per sample count")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--family", default="mixed", choices=["exists", "relation", "mixed"],
                   help="generated family of coupling forms for part two (default mixed)")
    p.add_argument("--objects", type=int, default=6, help="objects per generated problem (part two)")
    p.add_argument("--problems", type=int, default=4, help="generated problems (part two)")
    p.add_argument("--smoke-test", action="store_true", help="tiny sizes, runs in seconds")
    return p


def make_problem(args):
    """A model and one grounding problem with its pointed-at set ``G``."""
    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.data.io import load_dataset
    from gal_ppl.joint import JointModel
    from gal_ppl.perception import featurize_dataset
    from gal_ppl.synth.benchmark import ensure_benchmark

    path = Path(args.data) if args.data else Path(args.out) / "data"
    if not args.data:
        ensure_benchmark(path, args.scenes, args.seed, progress=False)
    data = featurize_dataset(load_dataset(path))
    if args.model:
        model = JointModel.load(args.model)
    else:
        model = bootstrap(data, INITIAL, parser_passes=2 if args.smoke_test else 5, seed=args.seed)
    known = set(model.bank.names)
    # the example with the largest beam among those the model can pose and G makes possible
    best = None
    for ex in data.examples:
        if not set(ex.attributes) <= known:
            continue
        prob = model.problem(ex.sentence, data.scene(ex.scene), target=ex.target)
        if prob is not None and prob.classifiers:
            key = (len(prob.logical_forms), prob.num_objects)
            if best is None or key > best[0]:
                best = (key, ex, prob.detach())
    if best is None:
        raise SystemExit("no example the model can parse; train a model first (--model)")
    return best[1], best[2]


def timed(fn, repeat: int = 3):
    """``(result, best seconds of repeat)``."""
    best, out = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t)
    return out, best


def main(args) -> int:
    import torch

    torch.set_num_threads(1)
    from gal_ppl.inference import get_strategy

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    samples = [int(s) for s in args.samples.split(",")]
    if args.smoke_test:
        args.scenes, samples, args.seeds = min(args.scenes, 6), [30, 100, 300], 1
    example, problem = make_problem(args)
    print(f"example {example.id}: \u201c{example.sentence}\u201d, G = {list(example.target)}")
    print(f"  {len(problem.logical_forms)} logical forms, {problem.num_objects} objects, "
          f"classifiers {problem.classifiers}")

    strategies = {"enum": get_strategy("enum"), "exact": get_strategy("exact"),
                  "mcsat": get_strategy("mcsat", num_samples=1000, seed=args.seed)}
    results = {}
    with torch.no_grad():
        for name, s in strategies.items():
            post, secs = timed(lambda: s.posterior(problem), repeat=1 if name == "mcsat" else 3)
            results[name] = (post, secs)
    ref = results["exact"][0]
    print(f"\n{'strategy':<8} {'log P(G|x,O)':>13} {'time':>10}  max|Δz|   max|Δw| vs exact")
    for name, (post, secs) in results.items():
        dz = float((post.z - ref.z).abs().max())
        dw = float((post.w - ref.w).abs().max()) if ref.w.numel() else 0.0
        print(f"{name:<8} {float(post.log_likelihood):>13.6f} {secs * 1000:>8.2f} ms  {dz:.2e}  {dw:.2e}")

    print("\nP(z | x, O, G) over the beam (prior P(z|x) in brackets):")
    prior = problem.log_prior.exp()
    for i in torch.argsort(ref.z, descending=True)[:5].tolist():
        row = "  ".join(f"{n} {float(results[n][0].z[i]):.3f}" for n in results)
        print(f"  [{float(prior[i]):.3f}] {row}   {problem.logical_forms[i]}")
    print("\nP(w[o, c] = 1 | x, O, G) from exact (prior p_oc in brackets):")
    p = torch.sigmoid(problem.logits)
    for o, oid in enumerate(problem.object_ids):
        cells = "  ".join(f"{c} {float(ref.w[o, k]):.2f} [{float(p[o, k]):.2f}]"
                          for k, c in enumerate(problem.classifiers))
        print(f"  {oid}{'*' if bool(problem.target[o]) else ' '} {cells}")
    print("  (* = pointed at)")

    # MC-SAT's error against the number of samples: all components sampled, none solved exactly
    print("\nMC-SAT: max marginal error against the exact posterior")
    curve = []
    for n in samples:
        errs, secs = [], []
        for seed in range(args.seeds):
            s = get_strategy("mcsat", num_samples=n, burn_in=50, exact_components=False, seed=seed)
            t = time.perf_counter()
            post = s.posterior(problem)
            secs.append(time.perf_counter() - t)
            err = torch.cat([(post.z - ref.z).abs().flatten(), (post.w - ref.w).abs().flatten()])
            errs.append(float(err.max()))
        curve.append((n, sum(errs) / len(errs), sum(secs) / len(secs)))
        print(f"  {n:>6} samples: error {curve[-1][1]:.4f}  ({curve[-1][2]:.2f} s)")

    import io

    import matplotlib

    from gal_ppl.data.io import atomic_write_bytes

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ns = [c[0] for c in curve]
    fig, ax = plt.subplots(figsize=(5.5, 4))
    ax.loglog(ns, [max(c[1], 1e-6) for c in curve], "o-", label="MC-SAT, max |marginal error|")
    ax.loglog(ns, [curve[0][1] * (ns[0] / n) ** 0.5 for n in ns], "--", color="grey",
              label=r"$\propto 1/\sqrt{n}$")
    ax.set_xlabel("samples n")
    ax.set_ylabel("max error of P(z), P(w) vs exact")
    ax.set_title(f"\u201c{example.sentence}\u201d", fontsize=9)
    ax.legend()
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    atomic_write_bytes(out / "mcsat_error.png", buf.getvalue())
    print(f"plot: {out / 'mcsat_error.png'}")
    coupled_comparison(args, out)
    return 0


def coupled_comparison(args, out: Path) -> None:
    """Part two: exact, the relational Pyro story and MC-SAT side by side on coupling forms."""
    import io
    import math

    import matplotlib

    from gal_ppl.data.io import atomic_write_bytes
    from gal_ppl.experiments.compare import compare_strategies
    from gal_ppl.grounding.families import family_forms, generate_problem

    n = 100 if args.smoke_test else 300
    m, count = (min(args.objects, 5), min(args.problems, 2)) if args.smoke_test else (args.objects, args.problems)
    specs = ["exact", "enum:story=relational", f"mcsat:num_samples={n}",
             f"mcsat:num_samples={n},proposal=prior", f"mcsat:num_samples={n},rao_blackwell=false"]
    print(f"\n== forms that couple objects: family {args.family!r}, {m} objects, {count} problems ==")
    for f in family_forms(args.family):
        print(f"  {f}")
    print("the same from the command line:\n  .venv/bin/gal compare --family "
          f"{args.family} --objects {m} --problems {count} --seed {args.seed} --inference "
          + " ".join(f'"{s}"' for s in specs) + " --plot coupled.png")
    rows = {s: [] for s in specs}
    for k in range(count):
        problem = generate_problem(args.family, m, seed=args.seed + k)
        for r in compare_strategies(problem, specs, reference="exact"):
            rows[r.spec].append(r)
    print(f"\n{'strategy':<42} {'log P(G|x,O)':>13} {'time':>9} {'max err':>8} {'R-hat':>6} "
          f"{'log-se':>7} converged")
    for spec, rs in rows.items():
        ok = [r for r in rs if r.error is None]
        if not ok:
            print(f"{spec:<42} failed: {rs[0].error}")
            continue
        err = max((r.error_max for r in ok if r.error_max is not None), default=0.0)
        rh = [r.rhat for r in ok if r.rhat is not None and not math.isnan(r.rhat)]
        se = [r.diagnostics.get("log_likelihood_se") for r in ok]
        se = [x for x in se if isinstance(x, float)]
        conv = [r.diagnostics.get("converged") for r in ok if "converged" in r.diagnostics]
        print(f"{spec:<42} {sum(r.log_likelihood for r in ok) / len(ok):>13.6f} "
              f"{sum(r.seconds for r in ok) / len(ok) * 1000:>7.1f}ms {err:>8.4f} "
              f"{(f'{max(rh):.2f}' if rh else '-'):>6} {(f'{max(se):.4f}' if se else '-'):>7} "
              f"{('-' if not conv else f'{sum(map(bool, conv))}/{len(conv)}')}")
    print("(mean log P(G|x,O) and time per problem, max error of the z/w marginals against exact;\n"
          " R-hat of the proposal chains, log-se the standard error of the log P(G) estimate)")

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for spec, rs in rows.items():
        pts = [(r.seconds, max(r.error_max, 1e-16)) for r in rs
               if r.error is None and r.error_max is not None]
        if pts:
            ax.scatter(*zip(*pts), label=spec, s=20)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("seconds per problem")
    ax.set_ylabel("max |marginal error| vs exact")
    ax.set_title(f"family {args.family}, {m} objects", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    atomic_write_bytes(out / "coupled_compare.png", buf.getvalue())
    print(f"plot: {out / 'coupled_compare.png'}")


if __name__ == "__main__":
    sys.exit(main(build_parser().parse_args()))
