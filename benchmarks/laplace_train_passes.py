"""Passes of ``gal train`` to the final Joint F1: the paper's SGD M-step against the Laplace one.

Issue 23's protocol item: the paper protocol (``gal experiment paper``: toys, the seed-0 split,
a model bootstrapped on the supervised examples of the six initial attributes, online EM over
the training examples' pointing, minibatches of 4) should reach its final Joint F1 within 2
passes with the Laplace M-step of the new classifiers
(:class:`gal_ppl.learning.laplace_mstep.LaplaceMStep`, ``gal train --mstep laplace``), its
final F1 not lower than the SGD learner's. Both learners run here from the same bootstrapped
model, the same examples and seed, and the test examples' Joint F1 (micro, as ``gal experiment
paper`` reports it) is measured after every pass; the script prints the curves, the first pass
within ``--within`` (default 0.01) of each learner's final F1, and the seconds per pass.

``--learners laplace+lex`` also refits the new words' lexeme weights
(:class:`gal_ppl.learning.lexeme_mstep.LexemeMStep`, ``--mstep laplace-lexemes``);
``--warmup-passes 1 --spelling`` are the settings of ``gal experiment paper`` (the defaults here,
0 and off, are those of the figures measured before them).

    .venv/bin/python benchmarks/laplace_train_passes.py --passes 10
    .venv/bin/python benchmarks/laplace_train_passes.py --passes 10 --learners sgd,laplace,laplace+lex \
        --warmup-passes 1 --spelling --seed 1
    .venv/bin/python benchmarks/laplace_train_passes.py --passes 3 --learners laplace
    .venv/bin/python benchmarks/laplace_train_passes.py --passes 4 --learners laplace --swap
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from _common import add_data, add_seed, cli_parser


def _weights(model):
    """``(parser weights, [classifier parameters])``, detached copies."""
    return (model.parser.weights.detach().clone(), [p.detach().clone() for p in model.bank.parameters()])


def _install(model, weights) -> None:
    import torch  # noqa: PLC0415  torch off the script's --help path

    parser, bank = weights
    params = list(model.bank.parameters())
    if parser.shape != model.parser.weights.shape or [p.shape for p in params] != [b.shape for b in bank]:
        raise SystemExit("--swap: the model's parameters changed shape between passes")
    with torch.no_grad():
        model.parser.weights.copy_(parser)
        for p, b in zip(params, bank):
            p.copy_(b)


def swap_passes(model, kept, curve, new, f1, name: str) -> None:
    """Where a slow pass comes from: the test Joint F1 of the final model with the parser's
    weights of pass ``k`` (the final classifiers), and with the classifiers of pass ``k`` (the
    final parser), and with pass ``k``'s weights of the new words' lexemes only (``new``:
    their indices; the rest final), beside pass ``k``'s own and the final one; and how far each part moved in
    the pass (L2 norm of the change of the parser's weights and of the classifiers' parameters
    since the pass before; none for the first, whose start has other shapes: fit adds the new
    words first). Pass ``k``'s own F1, recomputed from the
    kept weights, must be the curve's (else the kept weights are not all the model learns)."""
    import torch  # noqa: PLC0415  torch off the script's --help path

    final = kept[-1]
    print(f"  {name:>8} --swap: pass k | F1 of pass k | parser of k + final classifiers | "
          "final parser + classifiers of k | new words' lexemes of k, the rest final | "
          "|dparser| | |dclassifiers| in pass k")
    prev = None
    for k, w in enumerate(kept):
        _install(model, (w[0], final[1]))
        parser_k = f1(model)
        _install(model, (final[0], w[1]))
        bank_k = f1(model)
        mixed = final[0].clone()
        mixed[new] = w[0][new]
        _install(model, (mixed, final[1]))
        lex_k = f1(model)
        _install(model, w)
        own = f1(model)
        if abs(own - curve[k]) > 1e-9:
            raise SystemExit(f"--swap: pass {k + 1}'s weights give F1 {own:.4f}, its curve {curve[k]:.4f}")
        dp = db = float("nan")
        if prev is not None:
            dp = float((w[0] - prev[0]).norm())
            db = float(torch.cat([(a - b).flatten() for a, b in zip(w[1], prev[1])]).norm())
        print(f"  {name:>8} --swap: {k + 1} | {own:.3f} | {parser_k:.3f} | {bank_k:.3f} | {lex_k:.3f} | "
              f"{dp:.3f} | {db:.3f}", flush=True)
        prev = w
    _install(model, final)


def main(args) -> None:
    import torch  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    torch.set_num_threads(1)
    from gal_ppl.bootstrap import bootstrap  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.data.io import load_dataset  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.evaluation import evaluate_model  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.experiments.splits import INITIAL, paper_split  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.inference import get_strategy  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.joint import JointModel  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.learning import OnlineEM  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.learning.laplace_mstep import LaplaceMStep  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.learning.lexeme_mstep import LexemeMStep  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.learning.online_em import PROTOCOL_BATCH_SIZE  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.perception import featurize_dataset  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.serve.defaults import model_digest  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.synth.benchmark import ensure_benchmark  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    root = Path(args.out or Path(tempfile.gettempdir()) / "gal-fewshot-teaching")
    root.mkdir(parents=True, exist_ok=True)
    source = (Path(args.data) if args.data else
              ensure_benchmark(root / f"toys{args.scenes}", scenes=args.scenes, seed=0, progress=False))
    data = featurize_dataset(load_dataset(source), progress=False)
    split = paper_split(data, seed=args.seed, initial=INITIAL)
    folder = root / ("model-" + "-".join(INITIAL) + ("" if args.seed == 0 else f"-split{args.seed}") + "-"
                     + model_digest(data, known=list(INITIAL), split=args.seed)
                     + ("-spelling" if args.spelling else ""))
    if not (folder / "model.json").exists():
        init = bootstrap(data, list(INITIAL), examples=split.init, seed=args.seed)
        init.parser.spelling = bool(args.spelling)   # as the protocol's bootstrap task sets it, after the fit
        init.save(folder)
    strategy = get_strategy("exact")
    print(f"{args.scenes} toys scenes, split seed {args.seed}: {len(split.train)} training examples "
          f"(pointing only), {len(split.test)} test examples; minibatches of {PROTOCOL_BATCH_SIZE}")
    finals = {}
    for name in [n for n in args.learners.split(",") if n]:
        model = JointModel.load(folder)
        curve, secs = [], []
        t_last = [time.perf_counter()]

        kept = []   # (parser weights, classifier parameters) after each pass, for --swap

        def callback(k, m, stats, curve=curve, secs=secs, t_last=t_last, kept=kept):
            secs.append(time.perf_counter() - t_last[0])
            if args.swap:
                kept.append(_weights(m))
            scores, _ = evaluate_model(m, data, strategy, split.test)
            curve.append(float(scores.f1))
            print(f"  {name:>8} pass {k + 1}: Joint F1 {scores.f1:.3f}  ({secs[-1]:.1f} s training, "
                  f"{stats.updates} updates)", flush=True)
            t_last[0] = time.perf_counter()

        msteps = ([LaplaceMStep(max_lessons=args.window, refit_every=args.refit_every, estep=args.estep,
                                 labels=args.labels, classifiers=args.classifiers)]
                  if name.startswith("laplace") else None)
        if name == "laplace+lex":
            msteps.append(LexemeMStep(learning_rate=args.learning_rate, l2=args.lex_l2,
                                      max_lessons=args.window, refit_every=args.refit_every,
                                      refit_examples=args.lex_refit_examples,
                                      labels=args.lex_labels))
        learner = OnlineEM(inference=strategy, passes=args.passes, seed=args.seed, progress=False,
                           learning_rate=args.learning_rate, warmup_passes=args.warmup_passes,
                           callback=callback, batch_size=PROTOCOL_BATCH_SIZE, msteps=msteps)
        learner.fit(model, data, split.train)
        final = curve[-1]
        first = next(i + 1 for i, f in enumerate(curve) if f >= final - args.within)
        finals[name] = final
        if args.swap:
            new = model.parser.lexeme_feature_indices(learner.new_words_.get("unknown_words", []))
            swap_passes(model, kept, curve, new,
                        lambda m: float(evaluate_model(m, data, strategy, split.test)[0].f1), name)
        print(f"{name:>8}: final Joint F1 {final:.3f} after {args.passes} passes; first within "
              f"{args.within} of it: pass {first}; mean {sum(secs) / len(secs):.1f} s a pass", flush=True)
    for other in ("laplace", "laplace+lex"):
        if "sgd" in finals and other in finals:
            print(f"final Joint F1, {other} - sgd: {finals[other] - finals['sgd']:+.3f}")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    ap.add_argument("--scenes", type=int, default=142)
    add_data(ap, help="dataset folder (default: the toys benchmark of --scenes scenes, generated into --out)")
    ap.add_argument("--warmup-passes", type=int, default=0,
                    help="OnlineEM's per-lesson first passes (gal experiment paper's default: 1)")
    ap.add_argument("--spelling", action="store_true",
                    help="the parser's spelling option on the supervised start (gal experiment paper's default)")
    ap.add_argument("--lex-l2", type=float, default=1.0,
                    help="laplace+lex: the L2 precision of the new words' lexeme weights")
    ap.add_argument("--lex-refit-examples", type=int, default=None,
                    help="laplace+lex: refit every N examples instead of every --refit-every updates")
    ap.add_argument("--lex-labels", choices=("posterior", "pointing"), default="posterior",
                    help="laplace+lex: the refit's target, the E-step's q(z) or q re-weighted to P0 (LexemeMStep)")
    add_seed(ap)
    ap.add_argument("--passes", type=int, default=10)
    ap.add_argument("--learners", default="sgd,laplace",
                    help="comma-separated: sgd, laplace (the classifiers' Laplace M-step), laplace+lex "
                         "(and the new words' lexeme weights refitted, LexemeMStep)")
    ap.add_argument("--window", type=int, default=4096, help="as gal train --window")
    ap.add_argument("--refit-every", type=int, default=8, help="as gal train --refit-every")
    ap.add_argument("--estep", choices=("stored", "rerun"), default="stored",
                    help="the Laplace M-step's E-step (gal train's is 'stored')")
    ap.add_argument("--labels", choices=("marginal", "responsibility", "hard"), default="hard",
                    help="the stored labels (gal train's: 'hard', chosen on split seed 1)")
    ap.add_argument("--classifiers", choices=("new", "all"), default="all",
                    help="what the Laplace M-step refits (gal train's: 'all', known ones in a trust region)")
    ap.add_argument("--learning-rate", type=float, default=0.1,
                    help="OnlineEM's learning rate (the SGD of whatever no other M-step owns: with the "
                         "Laplace M-step of every classifier, the parser's weights; default 0.1, gal train's)")
    ap.add_argument("--within", type=float, default=0.01)
    ap.add_argument("--swap", action="store_true",
                    help="after training, the F1 of the final model with each pass's parser or classifiers "
                         "(where the slow passes come from)")
    ap.add_argument("--out", default=None, help="cache folder for data and models (shared with fewshot_teaching.py)")
    main(ap.parse_args())
