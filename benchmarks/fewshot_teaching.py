"""Few-shot teaching of a new word through the ``gal serve`` page's code path (issue 23, item 4).

For every toys attribute ``A`` held out in turn: a model bootstrapped without it (the paper's
six initial attributes when ``A`` is not among them, else those six less ``A``), then a
nonsense word ("these are the glorp objects") taught through
:meth:`gal_ppl.serve.TeachingSession.teach` exactly as the page does, in lessons that each
point at every ``A`` object of one training scene in which no known attribute has the same
objects (no known attribute explains the pointing); a new colour gets 3 lessons, a new shape 5.
Then ``glorp`` is asked in 20 unseen (test-split) scenes, those with ``A`` objects first (the
toys test split has 15-22 of them), and the selection must be exactly ``A``'s objects (none,
in a scene without them). Three draws of lesson scenes are averaged.

Also: a **new name for a known attribute** (the default model, ``glorp`` taught to mean one of
its six attributes in 2 lessons, in scenes where no other known attribute explains the
pointing); beside each row a plain L2 logistic regression fitted on the same lessons' objects
alone (pointed-at positive, the rest negative; the attribute's channel, standardised as the
model's bank does) judged the same way; the largest change, over the known classifiers, of
per-object accuracy (``P > 0.5`` against the truth, every object of the test scenes) that the
lessons caused; and the seconds of one lesson (the whole ``teach`` call, with the page's look
before and after, and the part spent in the learner).

``--learner sgd`` runs the page's previous learner (plain online EM steps, no classifier
M-step) for comparison. Data and models are cached under ``--out`` (default: a folder
``gal-fewshot-teaching`` in the system's temporary folder).

    .venv/bin/python benchmarks/fewshot_teaching.py            # all 12 attributes, ~10 min
    .venv/bin/python benchmarks/fewshot_teaching.py --quick    # red, blue, cube, arch, known names
    .venv/bin/python benchmarks/fewshot_teaching.py --attributes "" --known-names "" --ask red,green,blue

``--ask`` compares "ask me" with random questions (issue 23's fourth target): one lesson, then
answers to questions about the objects of a pool of lesson scenes (``--ask-pool``) until 90% of
the unseen scenes are exactly right; "ask me" picks the object of the pool's scenes whose answer
the page is least sure of (``--ask-score entropy``, the page's; ``bald``: the largest expected
gain over the readings and the new classifier's weights; ``epig``: the gain about the pool's
other answers), random questions draw from the same objects.
"""

from __future__ import annotations

import argparse
import tempfile
import time
import zlib
from pathlib import Path

import numpy as np
from _common import cli_parser

SENTENCE = "these are the glorp objects"
COLOURS = ("red", "green", "blue", "yellow", "orange", "purple")
SHAPES = ("cube", "cylinder", "triangle", "arch", "sphere", "brick")


def lesson_arguments(ap: argparse.ArgumentParser, draws: int) -> None:
    """The options this benchmark and ``fewshot_diagnose.py`` share: the data, the draws of
    lesson scenes, the lessons per kind of attribute, a new colour's prior and the cache."""
    ap.add_argument("--scenes", type=int, default=142, help="toys scenes to render (the default benchmark's)")
    ap.add_argument("--draws", type=int, default=draws, help="draws of lesson scenes")
    ap.add_argument("--colour-lessons", type=int, default=3)
    ap.add_argument("--shape-lessons", type=int, default=5)
    ap.add_argument("--colour-prior", choices=("channel", "whitened"), default="channel",
                    help="a new colour's prior shape (gal_ppl.learning.fewshot.PRIOR_SHAPES)")
    ap.add_argument("--out", default=None, help="cache folder for data and models (shared by the few-shot benchmarks)")
    ap.add_argument("--exclusive-as", default="", help="data, prior or both (data,prior): how a new classifier's "
                    "refit sees mutual exclusivity (fewshot.EXCLUSIVE_DATA; default the learner's)")
    ap.add_argument("--background", default="model", help="the unlabelled background of a new classifier's "
                    "refit (gal_ppl.learning.generative): 'model' (the model folder's own, the page's), 'none', "
                    "or channels (e.g. color) given the bootstrap scenes' objects anew")
    ap.add_argument("--free", type=int, default=None, help="the background mixture's free components "
                    "(gal_ppl.learning.generative.MIXTURE.free; default the learner's)")
    ap.add_argument("--balance", default="", help="positive balance(s) (fewshot.POSITIVE_BALANCE; 0: none; "
                    "default the learner's)")
    ap.add_argument("--claims", choices=("on", "off"), default=None, help="the known classifiers' verdicts fix "
                    "the mixture's known kinds (generative.MIXTURE.claims; default the learner's)")
    ap.add_argument("--shown-weight", type=float, default=None, help="the weight a background object of a kind "
                    "a lesson left unpointed adds (generative.MIXTURE.shown_weight; 0: none; default the learner's)")
    ap.add_argument("--mix-space", default=None, help="the background mixture's summary space "
                    "(generative.MIXTURE.space: hue, circ, huecirc, ...; default the learner's)")
    ap.add_argument("--word-anchor", default=None, help="the mixture's word mean: 'fixed' at the lessons' "
                    "positives or a MAP anchored there by this many pseudo-objects (generative.MIXTURE.fix_new, "
                    "new_prior; default the learner's)")
    ap.add_argument("--refit-columns", default=None, help="the colour summary whose features alone a new "
                    "colour weighs (fewshot.REFIT_COLUMNS['color']: abhue, hue, huelab, lab), or 'all'; "
                    "default the learner's")
    ap.add_argument("--known-prior", choices=("laplace", "region"), default=None, help="a known classifier's "
                    "prior in the refit: its Laplace posterior on the kept objects or the trust region alone "
                    "(fewshot.KNOWN_LAPLACE; default the learner's)")
    ap.add_argument("--shape-bins", choices=("on", "off"), default=None, help="the toys scenes featurised with "
                    "the shape channel's extents and ratios binned (on: the fast-bins extractor) or not (off: fast); "
                    "default the page's (gal_ppl.serve.defaults.SERVE_EXTRACTOR)")
    ap.add_argument("--known-seen", choices=("once", "again"), default=None, help="a lesson's object the model "
                    "was trained on: left out of a known classifier's evidence (once) or counted again "
                    "(fewshot.KNOWN_SEEN_ONCE; default the learner's)")


def extension(scene, attribute):
    return frozenset(o.id for o in scene.objects if o.has(attribute))


def eligible_scenes(data, scene_ids, attribute, known):
    """Scenes with ``attribute`` objects whose set no known attribute (other than itself) has."""
    out = []
    for sid in scene_ids:
        s = data.scene(sid)
        ext = extension(s, attribute)
        if ext and all(extension(s, k) != ext for k in known if k != attribute):
            out.append(sid)
    return out


def plain_lr(model, data, lessons, attribute, channel):
    """L2 logistic regression (C = 1, sklearn's default) on the lessons' objects, features
    standardised by the model's channel statistics; returns a predictor of sets."""
    import torch  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    bank = model.bank
    xs, ys = [], []
    for sid in lessons:
        s = data.scene(sid)
        for o in s.objects:
            xs.append(np.asarray(o.features[channel], dtype=np.float64))
            ys.append(1.0 if o.has(attribute) else 0.0)
    x = bank.standardise(channel, np.stack(xs), dtype=torch.float64)
    y = torch.tensor(ys, dtype=torch.float64)
    w = torch.zeros(x.shape[1], dtype=torch.float64, requires_grad=True)
    b = torch.zeros((), dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([w, b], max_iter=500, line_search_fn="strong_wolfe", tolerance_grad=1e-10)

    def closure():
        opt.zero_grad()
        loss = torch.nn.functional.binary_cross_entropy_with_logits(x @ w + b, y, reduction="sum") + 0.5 * w @ w
        loss.backward()
        return loss

    opt.step(closure)

    def predict(scene):
        xq = bank.standardise(channel, np.stack([np.asarray(o.features[channel], dtype=np.float64)
                                                 for o in scene.objects]), dtype=torch.float64)
        with torch.no_grad():
            p = torch.sigmoid(xq @ w + b)
        return frozenset(o.id for o, pi in zip(scene.objects, p) if pi > 0.5)

    return predict


def known_accuracy(model, data, scene_ids, names):
    """Per-object accuracy (P > 0.5 against the truth) of each classifier in ``names``."""
    import torch  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    from gal_ppl.joint import scene_features  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    right = {n: 0 for n in names}
    total = 0
    for sid in scene_ids:
        s = data.scene(sid)
        with torch.no_grad():
            p = model.bank.probs(scene_features(s, sorted(set(model.bank.channels))), list(names))
        for j, o in enumerate(s.objects):
            for k, n in enumerate(names):
                right[n] += int((float(p[j, k]) > 0.5) == o.has(n))
        total += len(s.objects)
    return {n: 100.0 * r / max(1, total) for n, r in right.items()}


def model_for(root, data, split_seed, known):
    from gal_ppl.bootstrap import bootstrap  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.experiments.splits import paper_split  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.joint import JointModel  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.serve.defaults import model_digest  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    # keyed by the code version and the data as well: an old bootstrap does not outlive an upgrade
    folder = root / ("model-" + "-".join(known) + "-" + model_digest(data, known=list(known), split=split_seed))
    if not (folder / "model.json").exists():
        split = paper_split(data, seed=split_seed, initial=known)
        bootstrap(data, list(known), examples=split.init).save(folder)
    return JointModel.load(folder)


def validation_draw(data, split, pool, attribute, n_lessons, draw, judge):
    """The validation split's draw ``draw`` (seed ``100 + draw``): ``n_lessons`` lesson scenes
    of ``pool`` and the ``judge`` training scenes that are not lessons, those with the attribute
    first."""
    rng = np.random.default_rng([100 + draw, zlib.crc32(attribute.encode())])
    lessons = [pool[i] for i in sorted(rng.choice(len(pool), size=n_lessons, replace=False))]
    val = sorted([s for s in split.train_scenes if s not in lessons],
                 key=lambda s: not extension(data.scene(s), attribute))[:judge]
    return lessons, val


def toys_data(args):
    """``(cache folder, featurised toys data set)`` of ``args.out`` and ``args.scenes``, with
    the page's extractor (:data:`gal_ppl.serve.defaults.SERVE_EXTRACTOR`) unless
    ``--shape-bins`` names one: a feature cache is one file per extractor name, and the data's
    digest keys every model bootstrapped from it, so the two featurisations are cached apart."""
    from gal_ppl.data.io import load_dataset  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.perception import featurize_dataset  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.serve.defaults import SERVE_EXTRACTOR  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.synth.benchmark import ensure_benchmark  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    root = Path(args.out or Path(tempfile.gettempdir()) / "gal-fewshot-teaching")
    root.mkdir(parents=True, exist_ok=True)
    data_dir = ensure_benchmark(root / f"toys{args.scenes}", scenes=args.scenes, seed=0, progress=False)
    bins = getattr(args, "shape_bins", None)
    extractor = SERVE_EXTRACTOR if bins is None else "fast-bins" if bins == "on" else "fast"
    return root, featurize_dataset(load_dataset(data_dir), extractor=extractor, progress=False)


def with_background(model, data, split, channels):
    """The model with the background its folder keeps (``channels`` ``None``: a bootstrapped
    model's, its bootstrap scenes' objects, :mod:`gal_ppl.perception.background`), none (``[]``),
    or the objects of its own bootstrap scenes (``split.init``'s, unique feature rows) set anew
    on each of ``channels`` (:func:`gal_ppl.perception.background.set_background`)."""
    import torch  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    from gal_ppl.perception.background import backgrounds, set_background  # noqa: PLC0415  off --help's path

    if channels is None:
        return model
    for ch in list(backgrounds(model)):
        set_background(model, ch, None)
    scenes = sorted({e.scene for e in split.init})
    for ch in channels:
        x = np.stack([np.asarray(o.features[ch], dtype=np.float64) for s in scenes for o in data.scene(s).objects])
        set_background(model, ch, torch.unique(torch.tensor(x), dim=0))
    return model


def mixture_options(args):
    """``--free``: the background mixture's free components, set on the learner's ``MIXTURE``."""
    import dataclasses  # noqa: PLC0415

    from gal_ppl.learning import fewshot, generative  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    if getattr(args, "free", None) is not None:
        generative.MIXTURE = dataclasses.replace(generative.MIXTURE, free=int(args.free))
    if getattr(args, "claims", None) is not None:
        generative.MIXTURE = dataclasses.replace(generative.MIXTURE, claims=args.claims == "on")
    if getattr(args, "shown_weight", None) is not None:
        generative.MIXTURE = dataclasses.replace(generative.MIXTURE, shown_weight=float(args.shown_weight))
    if getattr(args, "mix_space", None) is not None:
        generative.MIXTURE = dataclasses.replace(generative.MIXTURE, space=args.mix_space)
    anchor = getattr(args, "word_anchor", None)
    if anchor is not None:
        fixed = anchor == "fixed"
        generative.MIXTURE = dataclasses.replace(generative.MIXTURE, fix_new=fixed,
                                                 new_prior=generative.MIXTURE.new_prior if fixed else float(anchor))
    cols = getattr(args, "refit_columns", None)
    if cols is not None:
        if cols != "all" and cols not in generative.COLOUR_PARTS:
            raise SystemExit(f"--refit-columns: all or one of {sorted(generative.COLOUR_PARTS)}, got {cols!r}")
        fewshot.REFIT_COLUMNS.pop("color", None)
        if cols != "all":
            fewshot.REFIT_COLUMNS["color"] = cols
    if getattr(args, "known_prior", None) is not None:
        fewshot.KNOWN_LAPLACE = args.known_prior == "laplace"
    if getattr(args, "known_seen", None) is not None:
        fewshot.KNOWN_SEEN_ONCE = args.known_seen == "once"
    return (f"{generative.MIXTURE}, new colours weigh {fewshot.REFIT_COLUMNS.get('color', 'all')} features, "
            f"known prior {'Laplace' if fewshot.KNOWN_LAPLACE else 'trust region'}, trained objects counted "
            f"{'once' if fewshot.KNOWN_SEEN_ONCE else 'again'}")


def background_channels(args):
    """``--background``: ``model`` (``None``: the model folder's own), ``none`` (``[]``) or channels."""
    got = getattr(args, "background", "model")
    if got == "model":
        return None
    return [] if got == "none" else [c for c in got.split(",") if c]


def run_case(args, root, data, split, attribute, known, n_lessons, draws):
    from gal_ppl.serve import TeachingSession  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    channel = data.attributes[attribute]
    pool = eligible_scenes(data, split.train_scenes, attribute, known)
    # unseen scenes with the attribute first; then, to make up the number, ones without it
    # (where the right answer is to select nothing)
    tests = sorted(split.test_scenes, key=lambda sid: not extension(data.scene(sid), attribute))[:args.test]
    rows = []
    for d in range(draws):
        rng = np.random.default_rng([d, zlib.crc32(attribute.encode())])
        lessons = [pool[i] for i in sorted(rng.choice(len(pool), size=min(n_lessons, len(pool)), replace=False))]
        model = with_background(model_for(root, data, 0, known), data, split, background_channels(args))
        names = [n for n in model.bank.names]
        acc0 = known_accuracy(model, data, split.test_scenes, names)
        session = TeachingSession(model, {sid: data.scene(sid) for sid in lessons + tests}, Path(tempfile.mkdtemp()),
                                  lesson_passes=args.passes, learning_rate=args.lr, mstep=args.learner == "mstep")
        t_teach, c_teach = [], []
        for sid in lessons:
            t0, c0 = time.perf_counter(), time.process_time()
            session.teach(SENTENCE, sid, sorted(extension(data.scene(sid), attribute)))
            t_teach.append(time.perf_counter() - t0)
            c_teach.append(time.process_time() - c0)
        acc1 = known_accuracy(session.model, data, split.test_scenes, names)
        damage = max((abs(acc1[n] - acc0[n]) for n in names if n != attribute), default=0.0)
        right = sum(frozenset(session.look(SENTENCE, sid)["selected"]) == extension(data.scene(sid), attribute)
                    for sid in tests)
        lr = plain_lr(session.model, data, lessons, attribute, channel)
        lr_right = sum(lr(data.scene(sid)) == extension(data.scene(sid), attribute) for sid in tests)
        top = session.lexemes(SENTENCE).get("glorp", [{"constants": [], "weight": 0.0}])[0]
        rows.append({"right": right, "lr_right": lr_right, "tests": len(tests), "damage": damage,
                     "teach_s": float(np.mean(t_teach)), "teach_cpu_s": float(np.mean(c_teach)),
                     "top": " ".join(top["constants"]) or "-",
                     "lessons": lessons})
    return rows


def run_asking(args, root, data, attribute, known, how, draw):
    """One lesson, then answers to questions until 90% of the unseen scenes are exactly right:
    ``how`` = "ask" (the object of largest expected gain over the pool's scenes,
    :func:`gal_ppl.serve.asking.best_question_among` with the new classifiers' logit
    variances) or "random" (a uniformly drawn object of the same pool). Returns the number of
    answers (``args.max_answers + 1`` when never reached) and the accuracy after each.
    ``args.ask_score``: "bald" (the reading and weights, :mod:`gal_ppl.serve.asking`),
    "bald-installed" (the same with the top reading's classifier the one the page selects
    with, :func:`gal_ppl.serve.asking_pool.installed_reading_logits`) or "epig" (the pool's
    predictions, :func:`gal_ppl.serve.asking_pool.best_question_in_pool`) or "entropy" (the
    answer's entropy at the point estimates, :func:`~gal_ppl.serve.asking_pool.best_question_by_answer_entropy`);
    ``args.ask_on`` "validation": lesson draws of seeds 100, 101, ... judged on training scenes
    that are not in the draw's pool (how the score was chosen), instead of the unseen test
    scenes. ``args.ask_log`` prints each question."""
    from gal_ppl.experiments.splits import paper_split  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.learning.logit_uncertainty import reading_logits  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.serve import TeachingSession  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.serve.asking import best_question_among  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.serve.asking_pool import (  # noqa: PLC0415  torch/gal_ppl off the script's --help path
        best_question_by_answer_entropy,
        best_question_in_pool,
        installed_reading_logits,
    )

    split = paper_split(data, seed=0, initial=known)
    pool = eligible_scenes(data, split.train_scenes, attribute, known)
    val = args.ask_on == "validation"
    rng = np.random.default_rng([100 + draw if val else draw, zlib.crc32(attribute.encode()), 7])
    picks = [pool[i] for i in rng.choice(len(pool), size=min(1 + args.ask_pool, len(pool)), replace=False)]
    first, qpool = picks[0], picks[1:]
    judged = [s for s in split.train_scenes if s not in picks] if val else split.test_scenes
    tests = sorted(judged, key=lambda sid: not extension(data.scene(sid), attribute))[:args.test]
    session = TeachingSession(model_for(root, data, 0, known), {sid: data.scene(sid) for sid in picks + tests},
                              Path(tempfile.mkdtemp()))
    session.teach(SENTENCE, first, sorted(extension(data.scene(first), attribute)))

    def accuracy():
        return sum(frozenset(session.look(SENTENCE, sid)["selected"]) == extension(data.scene(sid), attribute)
                   for sid in tests) / len(tests)

    asked: set = set()
    curve = [accuracy()]
    while curve[-1] < args.target and len(asked) < args.max_answers:
        left = [(sid, o) for sid in qpool for o in data.scene(sid).object_ids if (sid, o) not in asked]
        if not left:
            break
        if how == "ask":
            problems = {sid: session._problem(SENTENCE, data.scene(sid)) for sid in qpool}
            q = None
            if args.ask_score == "epig":
                q = best_question_in_pool(session.model, problems, {sid: data.scene(sid) for sid in qpool},
                                          exclude=asked, seed=len(asked))
            elif args.ask_score == "entropy":
                q = best_question_by_answer_entropy(session.model, problems, {sid: data.scene(sid) for sid in qpool},
                                                    exclude=asked)
            if q is None:
                logits = installed_reading_logits if args.ask_score == "bald-installed" else reading_logits
                forms = {sid: logits(session.model, data.scene(sid), problems[sid]) for sid in qpool}
                q = best_question_among(problems, form_logits=forms, exclude=asked)
            sid, oid = q["scene"], q["object"]
        else:
            sid, oid = left[int(rng.integers(len(left)))]
        asked.add((sid, oid))
        session.answer(SENTENCE, sid, oid, oid in extension(data.scene(sid), attribute))
        curve.append(accuracy())
        if args.ask_log:
            kinds = ",".join(a for a in data.attributes if data.scene(sid).object(oid).has(a))
            print(f"    {attribute} draw {draw} {how}: {sid}/{oid} ({kinds}) -> accuracy {curve[-1]:.2f}", flush=True)
    reached = len(asked) if curve[-1] >= args.target else args.max_answers + 1
    return reached, curve


def main(args) -> None:
    import torch  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    torch.set_num_threads(1)
    from gal_ppl.experiments.splits import INITIAL, paper_split  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.learning import fewshot  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    fewshot.PRIOR_SHAPES["color"] = args.colour_prior
    if args.exclusive_as:
        fewshot.EXCLUSIVE_DATA = args.exclusive_as == "data"
    if args.balance:
        fewshot.POSITIVE_BALANCE = float(args.balance)
    root, data = toys_data(args)
    split = paper_split(data, seed=0)
    if args.quick:
        held, names = ["red", "blue", "cube", "arch"], ["purple", "sphere"]
    else:
        held = [a for a in args.attributes.split(",") if a]
        names = [a for a in args.known_names.split(",") if a]
    print(f"exclusivity as {'data' if fewshot.EXCLUSIVE_DATA else 'prior'}, positive balance "
          f"{fewshot.POSITIVE_BALANCE:g}, colour prior {args.colour_prior}, background "
          f"{args.background}, mixture {mixture_options(args)}")
    print(f"{args.scenes} toys scenes (seed 0), learner {args.learner!r}, {args.draws} draws of lesson "
          f"scenes, up to {args.test} unseen test scenes each; 'glorp' taught through TeachingSession.teach")
    print(f"{'attribute':>9} {'case':>12} {'lessons':>7} {'exact sets':>11} {'plain LR':>9} "
          f"{'max known Δacc':>14} {'teach s':>8} {'cpu s':>8} {'top lexeme':>12}")
    summary: dict[str, list[float]] = {}

    def report(attr, case, n, rows):
        t = sum(r["tests"] for r in rows)
        pct = 100.0 * sum(r["right"] for r in rows) / max(1, t)
        lr = 100.0 * sum(r["lr_right"] for r in rows) / max(1, t)
        dmg = max(r["damage"] for r in rows)
        secs = float(np.mean([r["teach_s"] for r in rows]))
        cpu = float(np.mean([r["teach_cpu_s"] for r in rows]))
        tops = ",".join(sorted({r["top"] for r in rows}))
        summary.setdefault(case, []).append(pct)
        summary.setdefault(case + " LR", []).append(lr)
        summary.setdefault("teach_s", []).append(secs)
        summary.setdefault("teach_cpu_s", []).append(cpu)
        summary.setdefault("damage", []).append(dmg)
        print(f"{attr:>9} {case:>12} {n:>7} {pct:10.1f}% {lr:8.1f}% {dmg:13.1f}pt {secs:8.3f} {cpu:8.3f} {tops:>12}",
              flush=True)

    for attr in held:
        known = tuple(a for a in INITIAL if a != attr)
        case = "new colour" if attr in COLOURS else "new shape"
        n = args.colour_lessons if attr in COLOURS else args.shape_lessons
        report(attr, case, n, run_case(args, root, data, paper_split(data, seed=0, initial=known), attr,
                                       known, n, args.draws))
    for attr in names:
        report(attr, "new name", args.name_lessons,
               run_case(args, root, data, split, attr, tuple(INITIAL), args.name_lessons, args.draws))
    if args.ask:
        print(f"\n'ask me' against random questions: 1 lesson, then answers until {100 * args.target:.0f}% of "
              f"the unseen scenes are exactly right (at most {args.max_answers}; a pool of {args.ask_pool} "
              f"lesson scenes to ask about; {args.draws} draws)")
        need = {"ask": [], "random": []}
        for attr in [a for a in args.ask.split(",") if a]:
            known = tuple(a for a in INITIAL if a != attr)
            row = {}
            for how in ("ask", "random"):
                got = [run_asking(args, root, data, attr, known, how, d) for d in range(args.draws)]
                row[how] = [g[0] for g in got]
                need[how] += row[how]
            fmt = lambda xs: ",".join(str(x) if x <= args.max_answers else f">{args.max_answers}" for x in xs)  # noqa: E731
            print(f"{attr:>9}: answers needed, ask me {fmt(row['ask'])}; random {fmt(row['random'])}", flush=True)
        ratio = np.mean(need["ask"]) / max(1e-9, np.mean(need["random"]))
        print(f"mean answers needed (a draw that never got there counts {args.max_answers + 1}): ask me "
              f"{np.mean(need['ask']):.1f}, random {np.mean(need['random']):.1f}, ratio {ratio:.2f}")
    print()
    for case in ("new colour", "new shape", "new name"):
        if case in summary:
            print(f"mean {case}: {np.mean(summary[case]):.1f}% exactly right (plain LR "
                  f"{np.mean(summary[case + ' LR']):.1f}%) over {len(summary[case])} attribute(s)")
    if not summary:
        return
    print(f"largest change of a known classifier's per-object accuracy: {max(summary['damage']):.1f} points")
    print(f"mean seconds of one lesson (TeachingSession.teach, with the page's two looks): wall "
          f"{np.mean(summary['teach_s']):.3f}, CPU {np.mean(summary['teach_cpu_s']):.3f} (one thread; the wall "
          "time includes waiting for a shared CPU)")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    lesson_arguments(ap, draws=3)
    ap.add_argument("--test", type=int, default=20, help="unseen scenes judged per draw")
    ap.add_argument("--passes", type=int, default=20, help="parser updates per lesson (the page's default)")
    ap.add_argument("--lr", type=float, default=0.1)
    ap.add_argument("--learner", choices=("mstep", "sgd"), default="mstep")
    ap.add_argument("--name-lessons", type=int, default=2)
    ap.add_argument("--attributes", default=",".join(COLOURS + SHAPES), help="attributes held out in turn")
    ap.add_argument("--known-names", default=",".join(["purple", "yellow", "sphere", "brick"]),
                    help="known attributes taught under a new name")
    ap.add_argument("--quick", action="store_true", help="red, blue, cube, arch; purple and sphere as names")
    ap.add_argument("--ask", default="", help="colours for the 'ask me' against random questions comparison")
    ap.add_argument("--ask-pool", type=int, default=4, help="lesson scenes the questions are about")
    ap.add_argument("--max-answers", type=int, default=12)
    ap.add_argument("--target", type=float, default=0.9)
    ap.add_argument("--ask-score", choices=("bald", "bald-installed", "entropy", "epig"),
                    default="entropy",
                    help="how 'ask me' scores a question (gal_ppl.serve.asking or asking_pool)")
    ap.add_argument("--ask-on", choices=("test", "validation"), default="test",
                    help="judge the asking on the unseen test scenes or on a validation split of training scenes")
    ap.add_argument("--ask-log", action="store_true", help="print each question asked and the accuracy after it")
    main(ap.parse_args())
