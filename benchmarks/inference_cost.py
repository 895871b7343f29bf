"""Cost of one online-EM update (objective + backward) per inference strategy.

Paper-sized problems (Matuszek et al. 2012): a beam of N = 10 logical forms, conjunctions of
one or two attribute atoms over K classifiers, |O| objects. The parser is log-linear
(``log_prior = log_softmax(phi_x @ theta)``) and the classifiers logistic
(``logits = phi_o @ beta.T``), so every timed update includes the same upstream graph and
its backward to ``theta`` and ``beta``. Figures are printed as ratios to a bare closed-form
torch computation of the same loss and gradient (docs/model.md), measured in the same run:

    log P(G | x, O) = logsumexp_i [log P(z_i|x) + Σ_o (G_o lt_io + (1 - G_o) log1mexp(lt_io))],
    lt = S @ logsigmoid(logits).T       (S: the (N, K) incidence of classifiers per form)

``exact (cold)`` clears the per-beam compilation cache before each update (a beam never seen
before); ``exact`` reuses it (every later pass over the same sentences). Run::

    .venv/bin/python benchmarks/inference_cost.py [--quick] [--mcsat-samples 200]

The last table is the learner's own update, end to end on a bootstrapped model (parse the
sentence with the current weights, logits, objective, backward, step): the Pyro training
loop (``pyro.infer.SVI`` with :class:`~gal_ppl.learning.EMGuide`,
:class:`~gal_ppl.learning.EMLoss`, :class:`~gal_ppl.learning.OnlineSGD`)
against the same update written by hand (closed form, ``torch.autograd.grad``, ``p.add_``),
measured in the same run; the target is at most 1.5x.
"""

from __future__ import annotations

import math
import time

import torch
from _common import cli_parser


def make_problem(n: int, m: int, k: int, seed: int, orforms: bool = False):
    from gal_ppl.grounding import GroundingProblem
    from gal_ppl.logic import parse_lf

    colors = ["red", "green", "blue", "yellow", "orange", "purple"]
    shapes = ["cube", "cylinder", "triangle", "arch", "sphere", "brick"]
    names = (colors + shapes)[:k] if k <= 12 else (colors + shapes + [f"NEW{i}" for i in range(k - 12)])
    g = torch.Generator().manual_seed(seed)
    pred = {c: ("color" if c in colors or c.startswith("NEW") else "shape") for c in names}
    order = torch.randperm(len(names), generator=g).tolist()
    forms, seen, i = [], set(), 0
    while len(forms) < n:   # pairs walk through all K names, so every classifier is used
        a, b = names[order[(2 * i) % k]], names[order[(2 * i + 1) % k]]
        if i >= k // 2:     # past one sweep: random pairs
            a, b = (names[int(j)] for j in torch.randint(k, (2,), generator=g))
        i += 1
        if orforms and len(forms) % 3 == 2 and a != b:
            text = f"λx.{pred[a]}(x,{a}) ∨ ¬{pred[b]}(x,{b})"
        elif a == b or (i > k // 2 and len(forms) % 4 == 3):
            text = f"λx.{pred[a]}(x,{a})"
        else:
            text = f"λx.{pred[a]}(x,{a}) ∧ {pred[b]}(x,{b})"
        if text not in seen:
            seen.add(text)
            forms.append(parse_lf(text))
    classifiers = sorted({c for z in forms for c in _atoms(z)})
    d_parse, d_feat = 32, 16
    leaves = dict(theta=torch.randn(d_parse, generator=g).requires_grad_(),
                  phi_x=torch.randn(n, d_parse, generator=g),
                  beta=(0.3 * torch.randn(len(classifiers), d_feat, generator=g)).requires_grad_(),
                  phi_o=torch.randn(m, d_feat, generator=g))
    target = torch.rand(m, generator=g) < 0.4

    def build():
        lp = torch.log_softmax(leaves["phi_x"] @ leaves["theta"], 0)
        logits = leaves["phi_o"] @ leaves["beta"].T
        return GroundingProblem(forms, lp, classifiers, logits, [f"o{i}" for i in range(m)], target)
    return build, leaves


def _atoms(z):
    from gal_ppl.logic import unary_formula

    return unary_formula(z).atoms


def bare_closed_form(build, leaves):
    """The reference: conjunction closed form by hand, incidence precomputed once."""
    problem = build()
    col = {c: j for j, c in enumerate(problem.classifiers)}
    s = torch.zeros(len(problem.logical_forms), len(col))
    for i, z in enumerate(problem.logical_forms):
        for c in _atoms(z):
            s[i, col[c]] = 1.0
    target = problem.target

    def step():
        lp = torch.log_softmax(leaves["phi_x"] @ leaves["theta"], 0)
        logits = leaves["phi_o"] @ leaves["beta"].T
        lt = s @ torch.nn.functional.logsigmoid(logits).T
        lf = torch.log(-torch.expm1(lt))
        ll = (lp + torch.where(target, lt, lf).sum(1)).logsumexp(0)
        return torch.autograd.grad(ll, [leaves["theta"], leaves["beta"]])
    return step


def strategy_step(strategy, build, leaves, cold=False):
    from gal_ppl.grounding import kernel as base

    def step():
        if cold:
            base._compile.cache_clear()
            base.compile_form.cache_clear()
        obj = strategy.objective(build())
        return torch.autograd.grad(obj, [leaves["theta"], leaves["beta"]])
    return step


def timeit(fn, min_time: float) -> float:
    """Seconds per call: the fastest of 7 blocks of calls, after a warm-up (the machine is
    shared, so the minimum is the figure least disturbed by other work)."""
    fn()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < min_time / 5:
        fn()
        n += 1
    n = max(1, n)
    blocks = []
    for _ in range(7):
        t = time.perf_counter()
        for _ in range(n):
            fn()
        blocks.append((time.perf_counter() - t) / n)
    return min(blocks)


def main(args):
    import pyro

    torch.set_num_threads(1)
    pyro.enable_validation(False)
    from gal_ppl.inference import get_strategy

    sizes = [(10, 3, 6), (10, 5, 8), (10, 10, 12), (10, 20, 12)]   # (N, |O|, K)
    if args.quick:
        sizes = [(10, 5, 8)]
    strategies = {
        "exact": get_strategy("exact"),
        "auto": get_strategy("auto"),
        "enum-collapsed": get_strategy("enum", story="collapsed"),
        "enum-joint": get_strategy("enum", story="joint"),
    }
    try:
        strategies["mcsat"] = get_strategy("mcsat", num_samples=args.mcsat_samples)
    except Exception as exc:  # noqa: BLE001
        print(f"(mcsat unavailable: {exc})")
    print("one update = objective + backward to parser and classifier weights; "
          "each cell: ratio to the bare closed form, then milliseconds (fastest of 7 blocks)")
    for orforms in ([False, True] if not args.quick else [False]):
        print("\nbeam:", "conjunctions and or/not forms" if orforms else "conjunctions (the paper's)")
        header = f"{'N':>3} {'|O|':>4} {'K':>3} {'bare ms':>8}"
        names = ["exact (cold)"] + list(strategies)
        print(header + "".join(f"{n:>16}" for n in names))
        for n, m, k in sizes:
            build, leaves = make_problem(n, m, k, seed=m * 100 + k, orforms=orforms)
            base_t = timeit(bare_closed_form(build, leaves), args.min_time) if not orforms else math.nan
            row = f"{n:>3} {m:>4} {len(build().classifiers):>3} {base_t * 1e3:>8.3f}"
            ref = base_t
            cells = []
            for name in names:
                strat = strategies["exact"] if name == "exact (cold)" else strategies[name]
                t = timeit(strategy_step(strat, build, leaves, cold=name == "exact (cold)"),
                           args.min_time if not name.startswith(("enum-joint", "mcsat")) else args.min_time / 2)
                if orforms and name == "exact (cold)":
                    ref = t   # no bare form for or/not: ratios to exact (cold) instead
                cells.append(f"{t / ref:>9.2f}x {t * 1e3:>5.1f}" if math.isfinite(ref) else f"{t * 1e3:>13.2f}ms")
            print(row + "".join(f"{c:>16}" for c in cells))
        if orforms:
            print("(or/not beams: no bare closed form exists; ratios are to 'exact (cold)')")
    learner_update_ratio(args.min_time)


def learner_update_ratio(min_time: float) -> None:
    """The learner's per-example update: SVI + EM guide against the bare hand-written step."""
    import copy
    import sys
    from pathlib import Path

    import pyro

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    from test_learner import make_dataset

    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.inference.exact import ExactStrategy
    from gal_ppl.joint import scene_features
    from gal_ppl.learning import OnlineEM, add_new_words
    from gal_ppl.models.program import Lesson, register_parameters

    torch.manual_seed(0)
    ds = make_dataset(scenes=12)
    base = bootstrap(ds, ["yellow", "sphere"], parser_passes=5, seed=0)
    exs = list(ds.examples)
    add_new_words(base, [e.sentence for e in exs], {"color": 3, "shape": 3}, seed=0)
    channels = sorted(set(base.bank.channels))
    feats = {sid: scene_features(ds.scene(sid), channels) for sid in ds.scenes}

    def bare(model):
        strategy, state = ExactStrategy(), {"i": 0, "t": 0}

        def step():
            ex = exs[state["i"] % len(exs)]
            state["i"] += 1
            prob = model.problem(ex.sentence, ds.scene(ex.scene), target=ex.target, features=feats[ex.scene])
            ll = strategy.log_likelihood(prob)
            if not torch.isfinite(ll):
                return
            params = [model.parser.weights] + list(model.bank.parameters())
            grads = torch.autograd.grad(ll, params, allow_unused=True)
            lr = 0.1 / (1 + 1e-5 * state["t"])
            with torch.no_grad():
                for p, g in zip(params, grads):
                    if g is not None and torch.isfinite(g).all():
                        p.add_(g, alpha=lr)
            state["t"] += 1
        return step

    def svi(model, learner):
        state = {"i": 0}
        engine = learner.make_svi(model)

        def step():
            ex = exs[state["i"] % len(exs)]
            state["i"] += 1
            learner.step(engine, Lesson(ex.sentence, ds.scene(ex.scene), ex.target, feats[ex.scene]))
        return step

    m1, m2 = copy.deepcopy(base), copy.deepcopy(base)
    t_bare = timeit(bare(m1), min_time)
    with pyro.get_param_store().scope():
        register_parameters(m2)
        t_svi = timeit(svi(m2, OnlineEM(inference="exact", progress=False)), min_time)
    print("\nlearner update, end to end (parse + logits + objective + backward + step), "
          f"{len(exs)} examples cycled:")
    print(f"  bare hand-written step  {t_bare * 1e3:7.3f} ms")
    print(f"  Pyro SVI + EM guide     {t_svi * 1e3:7.3f} ms   ratio {t_svi / t_bare:.2f}x (target <= 1.5x)")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    ap.add_argument("--quick", action="store_true", help="one size, conjunctions only")
    ap.add_argument("--min-time", type=float, default=0.5, help="seconds of timing per cell")
    ap.add_argument("--mcsat-samples", type=int, default=200)
    main(ap.parse_args())
