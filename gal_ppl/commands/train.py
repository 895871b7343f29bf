"""gal train: online EM from pointing only (the paper's Section 4.2)."""

from __future__ import annotations

from pathlib import Path

from gal_ppl.commands._common import (
    add_data_selection,
    add_force,
    add_inference,
    check_data_folder,
    load_data,
    nonneg_float,
    nonneg_int,
    positive_float,
    positive_int,
    prepare_out,
    set_threads,
    strategy_from_args,
)
from gal_ppl.data.files import read_json

HELP = "learn new words and classifiers from (sentence, scene, pointed-at objects) by online EM"


def _new_count(text: str):
    return "auto" if text.strip().lower() == "auto" else nonneg_int(text)


def add_arguments(p):
    p.add_argument("data", metavar="DATA", help="dataset folder")
    p.add_argument("--init", required=True, metavar="MODEL", help="model from gal bootstrap")
    p.add_argument("-o", "--out", required=True, metavar="MODEL2", help="model folder to write "
                   "(also the checkpoint after every pass)")
    add_inference(p, default="exact")
    p.add_argument("--passes", type=positive_int, default=10,
                   help="passes over the data (default 10, as the paper)")
    p.add_argument("--batch-size", type=positive_int, default=None, metavar="B",
                   help="lessons per online EM update (minibatch online EM; default 16, picked by "
                        "measurement: docs/experiments.md; 1 is the paper's per-example update)")
    p.add_argument("--lr", type=positive_float, default=0.1, help="learning rate (default 0.1)")
    p.add_argument("--decay", type=nonneg_float, default=1e-5,
                   help="lr_t = lr / (1 + decay t) (default 1e-5)")
    p.add_argument("--new", type=_new_count, default=3, metavar="K|auto",
                   help="new classifiers per channel (default 3); 'auto': one per unknown word on "
                        "every channel of the model, so distinct new words need not share one")
    p.add_argument("--mstep", choices=("sgd", "laplace", "laplace-lexemes", "fresh", "refit"), default="sgd",
                   help="M-step: sgd (default, the paper's), laplace (the classifiers by incremental EM "
                        "to the Laplace MAP; docs/model.md), laplace-lexemes (and the new words' lexeme "
                        "weights refitted to their optimum), fresh (the paper's step with the new words' lexeme "
                        "gradients scaled up and the new classifiers' down) or refit (fresh, and the new "
                        "classifiers refitted on their soft labels at the end of the first passes)")
    p.add_argument("--window", type=positive_int, default=4096, metavar="N",
                   help="laplace: lessons kept (default 4096)")
    p.add_argument("--refit-every", type=positive_int, default=8, metavar="K",
                   help="laplace: updates between refits (default 8)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume", action="store_true", help="continue from the checkpoint in MODEL2")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_force(p)
    add_data_selection(p)


def _msteps(args):
    from gal_ppl.learning.mstep_choices import training_msteps  # noqa: PLC0415  off gal --help's path

    return training_msteps(getattr(args, "mstep", "sgd"), learning_rate=args.lr, decay=args.decay,
                           window=args.window, refit_every=args.refit_every)


def run(args) -> int:
    check_data_folder(args.data)
    with prepare_out(args.out, "model", args, inputs=[args.data, args.init, args.examples]):
        set_threads()
        from gal_ppl.joint import JointModel  # noqa: PLC0415  off gal --help's path (loads torch)
        from gal_ppl.learning.online_em import (  # noqa: PLC0415  off gal --help's path (loads torch, pyro)
            PROTOCOL_BATCH_SIZE,
            OnlineEM,
        )
        from gal_ppl.perception.background import backgrounds, keep_background  # noqa: PLC0415  (torch)

        strategy = strategy_from_args(args.inference)
        init = JointModel.load(args.init)
        state_file = Path(args.out) / "learner.json"
        if args.resume and state_file.exists():
            read_json(state_file)  # a damaged checkpoint is an error naming it, not a traceback
            JointModel.load(args.out)
        ds = load_data(args, extractor=args.extractor or init.extractor)
        if not backgrounds(init):   # a folder from before models kept one: the training scenes' objects
            keep_background(init, [ds.scene(s) for s in sorted({e.scene for e in ds.examples})])
        learner = OnlineEM(inference=strategy, passes=args.passes, learning_rate=args.lr,
                           decay=args.decay, seed=args.seed,
                           new_classifiers=("auto" if args.new == "auto" else
                                            {"color": args.new, "shape": args.new}),
                           progress=not args.quiet, checkpoint=args.out, msteps=_msteps(args),
                           batch_size=PROTOCOL_BATCH_SIZE if args.batch_size is None else args.batch_size)
        if args.resume and OnlineEM.load_state(args.out) is not None:
            model, learner = learner.resume(args.out, ds)
        else:
            if args.resume:
                print(f"no checkpoint in {args.out}; starting from {args.init}")
            model = init
            learner.fit(model, ds)
        if not (Path(args.out) / "model.json").exists():  # e.g. every pass was already done
            model.save(args.out)
    for s in learner.history_:
        print(f"pass {s.index + 1}: {s.updates} updates, {s.skipped_inconsistent} skipped (no consistent "
              f"parse), {s.skipped_empty} empty beams, mean log P(G|x,O) = {s.mean_log_likelihood:.3f}, "
              f"{s.seconds:.1f} s")
    print(f"model written to {Path(args.out)}")
    return 0
