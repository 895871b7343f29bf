"""Parser speed and accuracy on synthetic toys sentences.

Trains on sentences about six attributes (yellow, orange, purple, cylinder, sphere, brick),
then prints: exact-match accuracy of the top logical form on held-out sentences using only
those attributes (target >= 0.9), how often sentences about the other six attributes have
those words skipped, and sentences per second at beam 10 on one core (target >= 200).

Then the online learner's workload (``--learn N`` sentences, 0 to skip): the new-word lexicon
of :func:`gal_ppl.learning.add_new_words` (three new constants per channel; every
unknown word paired with every constant and with none) and ``--learn-passes`` passes that
parse every sentence and step the weights (ascent on log P of the top form, a stand-in for
the EM step), with the straightforward chart (``cky_reference``, every item made, sorted and
pruned), with the fast one (``cky``, what ``Parser.parse`` uses) and with the fast one and the
chart cache on (:mod:`gal_ppl.ccg.cache`), after one untimed warm-up run that fills the
logical-form caches; it prints ms per parse for each pass and the ratios, and checks that the
runs end with the same weights (the fast chart and the cache are exact).

With ``--profile-training DIR`` (a featurised dataset folder, e.g. the default toys benchmark)
it instead profiles the real learner (cProfile): the paper split (seed 0), the supervised start
and ``--profile-passes`` passes of online EM with exact inference, and prints where the
training time goes: parsing, building the grounding problem, the E-step and objective,
autograd's backward pass, the rest.

    .venv/bin/python benchmarks/parser_speed.py [--train 300] [--test 500] [--passes 5] [--beam 10]
                                                [--learn 300] [--learn-passes 5]
    .venv/bin/python benchmarks/parser_speed.py --profile-training DIR [--profile-passes 2]

``--compare-chart REV`` also times ``cky`` with ``chart.py`` of git revision ``REV`` against
this checkout's on the learner workload. (The beam reuse's modes, ``--learner-reuse``, went
with it: ``benchmarks/parse_core.py`` times the learner's parses.)
"""

from __future__ import annotations

import time

from _common import add_seed, cli_parser


def main(args) -> None:
    import torch

    from gal_ppl.ccg import Parser, tokenize
    from gal_ppl.logic import canonical, parse_lf
    from gal_ppl.synth.sentences import sample_descriptions

    torch.set_num_threads(1)
    six = (["yellow", "orange", "purple"], ["cylinder", "sphere", "brick"])
    other = (["red", "green", "blue"], ["cube", "triangle", "arch"])

    train = sample_descriptions(args.train, *six, seed=args.seed)
    t0 = time.perf_counter()
    parser = Parser(beam=args.beam, passes=args.passes, seed=args.seed).fit([(s, z) for s, z, _ in train])
    fit_s = time.perf_counter() - t0
    test = sample_descriptions(args.test, *six, seed=args.seed + 1)
    t0 = time.perf_counter()
    hits = 0
    for s, z, _ in test:
        r = parser.parse(s, beam=args.beam)
        hits += r.logical_forms[:1] == [canonical(parse_lf(z))]
    dt = time.perf_counter() - t0
    unseen = sample_descriptions(args.test, *other, seed=args.seed + 2)
    skipped = 0
    for s, _, words in unseen:
        r = parser.parse(s, beam=args.beam)
        attr_tokens = {t for w in words for t in tokenize(w)}
        skipped += attr_tokens <= set(r.skipped)
    print(f"training: {len(train)} sentences, {args.passes} passes, {fit_s:.2f} s; "
          f"{len(parser.lexicon.lexemes)} lexemes, {len(parser.lexicon.templates)} templates, "
          f"{len(parser.features)} features")
    print(f"held-out exact match (six attributes): {hits / len(test):.3f} ({hits}/{len(test)})")
    print(f"other six attributes: their words skipped in {skipped / len(unseen):.3f} of sentences")
    print(f"speed at beam {args.beam}: {len(test) / dt:.0f} sentences/s ({1000 * dt / len(test):.2f} ms each)")
    if args.learn:
        learner_workload(parser, other, args)


def learner_workload(trained, other, args) -> None:
    import copy

    import numpy as np

    from gal_ppl.ccg import tokenize
    from gal_ppl.synth.sentences import sample_descriptions

    sentences = [s for s, _, _ in sample_descriptions(args.learn, *other, seed=args.seed + 3)]
    base = copy.deepcopy(trained)
    new = [f"NEW{i}" for i in range(6)]
    for i, c in enumerate(new):
        base.add_constant(c, "color" if i < 3 else "shape")
    existing = sorted({cs for (_, cs) in base.lexeme_weights() if cs})
    for word in sorted({t for s in sentences for t in tokenize(s)} - base.vocabulary()):
        for consts in [(c,) for c in new] + existing + [()]:
            base.add_lexeme((word,), consts)

    def run(cache_size: int, reference: bool = False):
        import gal_ppl.ccg.parser as parser_module
        from gal_ppl.ccg import chart_core
        from gal_ppl.ccg.chart import cky, cky_reference

        p = copy.deepcopy(base)
        p.cache_size = cache_size
        order = np.random.default_rng(args.seed).permutation(len(sentences))
        times = []
        parser_module.cky = cky_reference if reference else cky
        core = chart_core.set_parser_core("python") if reference else chart_core.parser_core()
        try:
            for _ in range(args.learn_passes):
                spent = 0.0
                for i in order:
                    t0 = time.process_time()  # CPU time: the machine may be shared
                    r = p.parse(sentences[i], beam=args.beam)
                    spent += time.process_time() - t0
                    if len(r):
                        import torch

                        g, = torch.autograd.grad(r.log_probs()[0], p.weights)
                        with torch.no_grad():
                            p.weights.add_(g, alpha=args.learn_rate)
                times.append(1000 * spent / len(sentences))
        finally:
            parser_module.cky = cky
            chart_core.set_parser_core(core)
        return p, times

    run(0, reference=True)  # warm-up: the logical-form caches of the combinators fill once per process
    ref, t_ref = run(0, reference=True)
    off, t_off = run(0)
    on, t_on = run(args.cache_size)
    off2, t_off2 = run(0)  # the baseline again, after: the machine's load drifts
    same = float((off.weights - on.weights).detach().abs().max())
    same_ref = float((off.weights - ref.weights).detach().abs().max())
    print(f"learner workload: {len(sentences)} sentences, {len(base.lexicon.lexemes)} lexemes, "
          f"{args.learn_passes} passes; ms per parse by pass")
    print("  reference chart: " + " ".join(f"{t:.2f}" for t in t_ref) + f"  (total {sum(t_ref):.2f})")
    print("  fast chart:      " + " ".join(f"{t:.2f}" for t in t_off) + f"  (total {sum(t_off):.2f})")
    print("  cache on:        " + " ".join(f"{t:.2f}" for t in t_on) + f"  (total {sum(t_on):.2f})")
    print(f"  reference / fast: {sum(t_ref) / sum(t_off):.2f}; max |w_fast - w_reference| after the run: "
          f"{same_ref:.1e}")
    print(f"  cache on / off: {sum(t_on) / sum(t_off):.2f}; max |w_on - w_off| after the run: {same:.1e}; "
          f"cache {getattr(on, 'cache_stats', None)}")
    print("  fast chart again:" + " ".join(f" {t:.2f}" for t in t_off2) + f"  (total {sum(t_off2):.2f})")
    if args.compare_chart:
        compare_chart(base, sentences, args.compare_chart, args.beam)


def profile_training(args) -> None:
    """cProfile the online learner on a dataset; print the cumulative time of its parts."""
    import cProfile
    import pstats

    import torch

    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.data.io import load_dataset
    from gal_ppl.experiments.splits import INITIAL, paper_split
    from gal_ppl.perception import featurize_dataset

    try:
        from gal_ppl.learning import OnlineEM
    except ImportError:  # before the learner moved into gal_ppl/learning
        from gal_ppl.inference.learner import OnlineEM

    torch.set_num_threads(1)
    data = featurize_dataset(load_dataset(args.profile_training), progress=False)
    split = paper_split(data, seed=0)
    model = bootstrap(data, INITIAL, examples=split.init)
    learner = OnlineEM(inference="exact", passes=args.profile_passes, progress=False, seed=1)
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    learner.fit(model, data, split.train)
    prof.disable()
    wall = time.perf_counter() - t0
    stats = pstats.Stats(prof).stats

    def cumulative(path_end: str, name: str) -> float:
        return sum(v[3] for (f, _, fn), v in stats.items() if f.endswith(path_end) and fn == name)

    total = sum(v[2] for v in stats.values())  # all profiled time
    parse = cumulative("ccg/parser.py", "parse")
    parts = {"parse (Parser.parse)": parse,
             "grounding problem (JointModel.problem without parsing)":
                 cumulative("gal_ppl/joint.py", "problem") - parse,
             "autograd backward": sum(v[3] for (f, _, fn), v in stats.items() if "run_backward" in fn)}
    lfs = cumulative("ccg/category.py", "apply_lf") + cumulative("ccg/category.py", "compose_lf")
    roots = (cumulative("ccg/chart_fast.py", "fast_best_roots")
             - cumulative("ccg/chart_fast.py", "_root_candidates")
             + cumulative("ccg/chart.py", "score_roots") + cumulative("ccg/chart.py", "best_forms")
             + cumulative("ccg/chart.py", "best_roots"))
    inside = {"chart (CKY spans, pruning)": cumulative("ccg/chart_fast.py", "fast_chart")
              + cumulative("ccg/chart_fast.py", "_root_candidates")
              + cumulative("ccg/chart.py", "build_chart_reference")
              - lfs,
              "new logical forms (apply_lf/compose_lf cache misses)": lfs,
              "root features and the cut to the best forms": roots,
              "ParseResult (grouping, index tensors)": cumulative("ccg/result.py", "__init__")}
    updates = sum(h.updates for h in learner.history_)
    print(f"training: {args.profile_passes} passes, {updates} updates, {wall:.2f} s wall under cProfile "
          f"({total:.2f} s profiled); per pass {[round(h.seconds, 2) for h in learner.history_]}")
    for name, sec in parts.items():
        print(f"  {name:58s} {sec:7.2f} s  {100 * sec / total:5.1f}%")
        if name.startswith("parse"):
            for sub, t in inside.items():
                print(f"    {sub:56s} {t:7.2f} s  {100 * t / total:5.1f}%")
    rest = total - sum(parts.values())
    print(f"  {'the rest (E-step, M-step, Pyro, bookkeeping)':58s} {rest:7.2f} s  {100 * rest / total:5.1f}%")
    others = total - parse
    print(f"  parsing / everything else: {parse / others:.3f} (a ratio that a shared machine's load moves less)")
    print("  top functions by own time:")
    top = sorted(stats.items(), key=lambda kv: -kv[1][2])[:12]
    for (f, line, fn), v in top:
        print(f"    {v[2]:6.2f} s  {fn} ({'/'.join(f.split('/')[-2:])}:{line})")


def compare_chart(base, sentences, rev: str, beam: int) -> None:
    """CPU ms of ``cky`` on the learner workload's sentences with ``chart.py`` of git revision
    ``rev`` against this checkout's, alternating, 7 rounds (the minimum of each)."""
    import importlib.util
    import subprocess
    import tempfile
    from pathlib import Path

    from gal_ppl.ccg import chart as now
    from gal_ppl.ccg import tokenize

    root = Path(__file__).resolve().parent.parent
    src = subprocess.run(["git", "show", f"{rev}:gal_ppl/ccg/chart.py"], cwd=root, check=True,
                         capture_output=True, text=True).stdout
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "chart_then.py"
        path.write_text(src)
        spec = importlib.util.spec_from_file_location("chart_then", path)
        then = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(then)
    toks = [tokenize(s) for s in sentences]
    span = base.span_beam or beam
    words = max(base.lexicon.max_words, 1)
    for mod in (then, now):  # warm-up: each module's logical-form memos
        for t in toks:
            mod.cky(t, base, span, max_words=words, forms=beam)
    times: dict[str, list[float]] = {"then": [], "now": []}
    for _ in range(7):
        for name, mod in (("then", then), ("now", now)):
            t0 = time.process_time()
            for t in toks:
                mod.cky(t, base, span, max_words=words, forms=beam)
            times[name].append(time.process_time() - t0)
    a, b = min(times["then"]), min(times["now"])
    print(f"  cky with chart.py of {rev}: {1000 * a / len(toks):.3f} ms a parse, this checkout's "
          f"{1000 * b / len(toks):.3f}; now / then {b / a:.3f}")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    ap.add_argument("--train", type=int, default=300)
    ap.add_argument("--test", type=int, default=500)
    ap.add_argument("--passes", type=int, default=5)
    ap.add_argument("--beam", type=int, default=10)
    add_seed(ap)
    ap.add_argument("--learn", type=int, default=300, help="sentences of the learner workload (0: skip)")
    ap.add_argument("--learn-passes", type=int, default=5)
    ap.add_argument("--learn-rate", type=float, default=0.1, help="the workload's ascent step")
    ap.add_argument("--cache-size", type=int, default=4096, help="chart cache entries for the 'on' run")
    ap.add_argument("--profile-training", metavar="DIR", help="profile the online learner on this dataset")
    ap.add_argument("--profile-passes", type=int, default=2)
    ap.add_argument("--compare-chart", metavar="REV", help="also time cky with chart.py of this git revision")
    a = ap.parse_args()
    profile_training(a) if a.profile_training else main(a)
