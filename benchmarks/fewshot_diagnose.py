"""Why a taught word fails, on a validation split (never the benchmark's test scenes).

For each held-out attribute, as ``benchmarks/fewshot_teaching.py`` teaches it (the model
bootstrapped without it, "glorp" taught through ``TeachingSession.teach`` in lessons where no
known attribute explains the pointing) but with lesson draws of other seeds (100, 101, ...)
and judged on *training* scenes that were not lessons (those with the attribute first), it
prints: the share of scenes whose selection is exactly right; the share the new classifier
alone gets right (``P > 0.5``; the same number means the reading was not what failed); its
false positives and negatives, with the true attributes of the false positives of that
channel; and the word's top lexeme per draw (the reading the parser settled on).

    .venv/bin/python benchmarks/fewshot_diagnose.py --attributes red,orange,purple --draws 2
    .venv/bin/python benchmarks/fewshot_diagnose.py --exclusivity 0,1,3,10   # tune the prior's weight
    .venv/bin/python benchmarks/fewshot_diagnose.py --balance 0,0.5,1        # tune the positives' share
    .venv/bin/python benchmarks/fewshot_diagnose.py --attributes "" --names brick,purple   # a new name, 2 lessons
    .venv/bin/python benchmarks/fewshot_diagnose.py --attributes "" --names brick,purple --aside 24 --folds 0,1

``--aside K``: judge on unseen scenes, as the test is, not on the training scenes the known
classifiers were fitted on: each fold (``--folds``, seeds of the draw) sets ``K`` training scenes
aside, bootstraps the model without them (cached under ``--out``), draws the lessons from the
rest and judges the aside scenes (those with the attribute first, then ones without it, where
the right answer is none; ``--judge`` of them). The training scenes judged by default are the
known classifiers' own (a new name's selection is then just their fit, whatever the selection
rule), so a question about how readings become a selection needs this. Beside the page's
selection (``argmax_G Σ_z P(z | x) P(G | z, O)``) every row also judges the set of the top
reading alone (``argmax_G P(G | z*, O)``, ``z* = argmax_z P(z | x)``) and the page's
selection under the existence presupposition (``argmax_{G ≠ ∅}``, :mod:`gal_ppl.inference.presuppose`).
``--boundary`` (with ``--names``) prints, per name, the known classifier alone before the
lessons and how many of its wrong objects, and of the lessons' objects, sit near its boundary
(``P`` 0.3-0.7); ``--known-seen`` once / again: a lesson's object the model was trained on left
out of a known classifier's refit or counted again (:data:`gal_ppl.learning.fewshot.KNOWN_SEEN_ONCE`).
``--known-accuracy`` (with ``--aside``) first prints the six known classifiers of each fold's
model, before any lesson, on its aside scenes: per object, per scene, and their wrong objects'
kinds. ``--shape-bins on|off``: the scenes featurised with the shape channel's extents and
ratios binned (``fast-bins``) or not (``fast``); the default is the page's extractor
(:data:`gal_ppl.serve.defaults.SERVE_EXTRACTOR`, ``fast-bins``); the models of each are cached apart.
``--integrate-scale on`` integrates a new classifier's prior scale out of the readings'
evidence (:data:`gal_ppl.learning.meanings.INTEGRATE_SCALE`).

``--exclusivity`` runs the whole diagnosis once per weight of mutual exclusivity in a new
classifier's prior (:data:`gal_ppl.learning.fewshot.EXCLUSIVITY`, which the page's learner
reads; ``--balance`` likewise the positives' share of a new classifier's likelihood,
:data:`~gal_ppl.learning.fewshot.POSITIVE_BALANCE`): how those defaults were chosen, on these
validation scenes only; ``--colour-prior whitened`` gives a new colour the within-class-covariance prior
(:func:`gal_ppl.learning.laplace.whitened_prior`) instead of the channel prior.
"""

from __future__ import annotations

import collections
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import cli_parser  # noqa: E402
from fewshot_teaching import (  # noqa: E402
    COLOURS,
    SENTENCE,
    background_channels,
    eligible_scenes,
    extension,
    lesson_arguments,
    mixture_options,
    model_for,
    toys_data,
    validation_draw,
    with_background,
)


def main(args) -> None:
    from gal_ppl.learning import fewshot, meanings  # noqa: PLC0415  torch off the --help path

    if args.integrate_scale is not None:
        meanings.INTEGRATE_SCALE = args.integrate_scale == "on"
    fewshot.PRIOR_SHAPES["color"] = args.colour_prior
    print(f"background {args.background}, mixture {mixture_options(args)}")
    for w in [float(v) for v in args.exclusivity.split(",") if v] or [fewshot.EXCLUSIVITY]:
        for r in [float(v) for v in args.balance.split(",") if v] or [fewshot.POSITIVE_BALANCE]:
            for as_data in [v == "data" for v in args.exclusive_as.split(",") if v] or [fewshot.EXCLUSIVE_DATA]:
                fewshot.EXCLUSIVITY, fewshot.POSITIVE_BALANCE, fewshot.EXCLUSIVE_DATA = w, r, as_data
                print(f"mutual exclusivity weight {w:g} (as {'data' if as_data else 'prior'}), positive balance {r:g}")
                diagnose(args)


def aside_model(args, root, data, split, known, fold):
    """``(model folder, scenes set aside)`` of ``--aside``'s fold ``fold``: the model
    bootstrapped on ``known`` without those scenes, cached under ``root``."""
    from gal_ppl.bootstrap import bootstrap  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.serve.defaults import model_digest  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    order = list(np.random.default_rng([fold, 777]).permutation(split.train_scenes))
    aside = set(order[:args.aside])
    digest = model_digest(data, known=list(known), split=0)
    folder = Path(root) / f"model-{'-'.join(known)}-aside{args.aside}-fold{fold}-{digest}"
    if not (folder / "model.json").exists():
        bootstrap(data, list(known), examples=[e for e in split.init if e.scene not in aside]).save(folder)
    return folder, aside


def known_accuracy_aside(args, root, data) -> None:
    """``--known-accuracy``: the known classifiers of each ``--aside`` fold's model (the six
    initial attributes, before any lesson) on that fold's aside scenes, per object (``P > 0.5``
    against the truth) and per scene (the classifier's set exactly the attribute's objects),
    summed over the folds."""
    import torch  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    from gal_ppl.experiments.splits import INITIAL, paper_split  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.joint import JointModel, scene_features  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    split = paper_split(data, seed=0, initial=tuple(INITIAL))
    obj = {a: 0 for a in INITIAL}
    scn = {a: 0 for a in INITIAL}
    wrong: dict[str, collections.Counter] = {a: collections.Counter() for a in INITIAL}
    n_obj = n_scn = 0
    for f in [int(v) for v in args.folds.split(",") if v]:
        folder, aside = aside_model(args, root, data, split, tuple(INITIAL), f)
        bank = JointModel.load(folder).bank
        for sid in sorted(aside):
            s = data.scene(sid)
            with torch.no_grad():
                p = bank.probs(scene_features(s, sorted(set(bank.channels))), list(INITIAL))
            for k, a in enumerate(INITIAL):
                mine = frozenset(o.id for j, o in enumerate(s.objects) if float(p[j, k]) > 0.5)
                scn[a] += mine == extension(s, a)
                for j, o in enumerate(s.objects):
                    ok = (float(p[j, k]) > 0.5) == o.has(a)
                    obj[a] += ok
                    if not ok:
                        ch = data.attributes[a]
                        kinds = "/".join(b for b in data.attributes if data.attributes[b] == ch and o.has(b))
                        wrong[a].update([("fn " if o.has(a) else "fp ") + (kinds or "-")])
            n_obj += len(s.objects)
            n_scn += 1
    for a in INITIAL:
        print(f"{a:>9} known, before lessons, on {n_scn} aside scenes ({n_obj} objects): per object "
              f"{100.0 * obj[a] / n_obj:5.1f}%, per scene {100.0 * scn[a] / n_scn:5.1f}%; wrong {dict(wrong[a])}",
              flush=True)


def aside_draws(args, root, data, split, attr, known, n):
    """``(model folder, lessons, judged scenes)`` per fold and draw of ``--aside`` (module docstring)."""
    import zlib  # noqa: PLC0415

    for f in [int(v) for v in args.folds.split(",") if v]:
        folder, aside = aside_model(args, root, data, split, known, f)
        pool = eligible_scenes(data, [s for s in split.train_scenes if s not in aside], attr, known)
        judged = sorted(aside, key=lambda s: (not extension(data.scene(s), attr), s))[:args.judge]
        for d in range(args.draws):
            rng = np.random.default_rng([200 + d, f, zlib.crc32(attr.encode())])
            yield folder, [pool[i] for i in sorted(rng.choice(len(pool), size=n, replace=False))], judged


def boundary_before(model, data, attr, lessons, judged):
    """``--boundary``: before the lessons, the known classifier ``attr`` alone (``P > 0.5``) on the
    judged scenes: scenes exactly right, wrong objects and those of them at ``P`` 0.3-0.7; and
    the lessons' objects and those of them at ``P`` 0.3-0.7."""
    import torch  # noqa: PLC0415

    from gal_ppl.joint import scene_features  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    bank, out = model.bank, collections.Counter()
    chans = sorted(set(bank.channels))
    for sid, is_lesson in [(s, True) for s in lessons] + [(s, False) for s in judged]:
        scene = data.scene(sid)
        with torch.no_grad():
            p = [float(v) for v in bank.probs(scene_features(scene, chans), [attr])[:, 0]]
        near = [0.3 < v < 0.7 for v in p]
        if is_lesson:
            out.update(lesson=len(p), lesson_near=sum(near))
            continue
        wrong = [(v > 0.5) != o.has(attr) for o, v in zip(scene.objects, p)]
        out.update(right=int(not any(wrong)), wrong=sum(wrong), wrong_near=sum(w and n for w, n in zip(wrong, near)))
    return out


def top_reading_set(model, scene, strategy):
    """The set of the most probable reading alone, ``argmax_G P(G | z*, O)``, and the page's
    selection under the existence presupposition (module docstring)."""
    import torch  # noqa: PLC0415

    from gal_ppl.grounding import GroundingProblem  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    choice = model.select(SENTENCE, scene, strategy)
    if choice is None:
        return frozenset(), frozenset()
    p = choice.problem
    i = int(torch.argmax(p.log_prior))
    one = GroundingProblem([p.logical_forms[i]], torch.zeros(1, dtype=p.log_prior.dtype), list(p.classifiers),
                           p.logits, list(p.object_ids), None, dict(p.info), list(p.relations), p.relation_logits)
    presupposed = model.select(SENTENCE, scene, strategy, presuppose=True)
    return frozenset(strategy.predict(one).selected), frozenset(presupposed.selected)


def diagnose(args) -> None:
    import torch  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    torch.set_num_threads(1)
    from gal_ppl.experiments.splits import INITIAL, paper_split  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.inference import get_strategy  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.joint import JointModel, scene_features  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.serve import TeachingSession  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    root, data = toys_data(args)
    if args.known_accuracy and args.aside:
        known_accuracy_aside(args, root, data)
    exact = get_strategy("exact")
    means = []
    cases = [(a, False) for a in args.attributes.split(",") if a] + [(a, True) for a in args.names.split(",") if a]
    for attr, as_name in cases:
        n = args.name_lessons if as_name else args.colour_lessons if attr in COLOURS else args.shape_lessons
        # a new name for a known attribute: the model keeps it (issue 23's third case)
        known = tuple(INITIAL) if as_name else tuple(k for k in INITIAL if k != attr)
        split = paper_split(data, seed=0, initial=known)
        pool = eligible_scenes(data, split.train_scenes, attr, known)
        ch = data.attributes[attr]
        right = alone = total = fp = fn = top_right = pres_right = 0
        fp_of: collections.Counter = collections.Counter()
        edge: collections.Counter = collections.Counter()
        tops: collections.Counter = collections.Counter()
        # one model loaded at a time (generators): the last one loaded owns Pyro's param store
        if args.aside:
            draws = ((JointModel.load(folder), lessons, val)
                     for folder, lessons, val in aside_draws(args, root, data, split, attr, known, n))
        else:
            draws = ((model_for(root, data, 0, known), *validation_draw(data, split, pool, attr, n, d, args.judge))
                     for d in range(args.draws))
        for loaded, lessons, val in draws:
            model = with_background(loaded, data, split, background_channels(args))
            if args.boundary and as_name:
                edge.update(boundary_before(model, data, attr, lessons, val))
            session = TeachingSession(model, {s: data.scene(s) for s in lessons + val},
                                      Path(tempfile.mkdtemp()))
            for sid in lessons:
                session.teach(SENTENCE, sid, sorted(extension(data.scene(sid), attr)))
            bank = session.model.bank
            new = [attr] if as_name else [c for c in bank.names
                                          if c.startswith("NEW") and bank.channel_of[c] == ch][:1]
            for sid in val:
                scene, truth = data.scene(sid), extension(data.scene(sid), attr)
                right += frozenset(session.look(SENTENCE, sid)["selected"]) == truth
                top_set, presupposed = top_reading_set(session.model, scene, exact)
                top_right += top_set == truth
                pres_right += presupposed == truth
                with torch.no_grad():
                    p = bank.probs(scene_features(scene, sorted(set(bank.channels))), new)[:, 0]
                mine = frozenset(o.id for o, pi in zip(scene.objects, p) if pi > 0.5)
                alone += mine == truth
                fp += len(mine - truth)
                fn += len(truth - mine)
                for o in scene.objects:
                    if o.id in mine - truth:
                        fp_of.update([a for a in data.attributes if data.attributes[a] == ch and o.has(a)] or ["-"])
                total += 1
            top = session.lexemes(SENTENCE).get("glorp", [{"constants": []}])[0]["constants"]
            tops.update([" ".join(top) or "-"])
        means.append(100.0 * right / total)
        label = attr + (" (name)" if as_name else "")
        if args.boundary and as_name:
            print(f"{label:>16}: before the lessons the known classifier alone {100.0 * edge['right'] / total:5.1f}%; "
                  f"its wrong objects {edge['wrong']}, {edge['wrong_near']} of them at P 0.3-0.7; the lessons' "
                  f"objects {edge['lesson']}, {edge['lesson_near']} of them at P 0.3-0.7", flush=True)
        print(f"{label:>16}: selection right {100.0 * right / total:5.1f}% (top reading's set "
              f"{100.0 * top_right / total:5.1f}%, presupposed {100.0 * pres_right / total:5.1f}%; {total} judged), "
              f"new classifier alone "
              f"{100.0 * alone / total:5.1f}%; false positives {fp} ({dict(fp_of)}), false negatives {fn}; "
              f"top lexeme {dict(tops)}", flush=True)
    if means:
        print(f"mean selection right: {np.mean(means):.1f}%")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    lesson_arguments(ap, draws=2)
    ap.add_argument("--attributes", default="red,orange,purple,blue,green,yellow")
    ap.add_argument("--judge", type=int, default=20, help="validation scenes judged per draw")
    ap.add_argument("--names", default="", help="known attributes taught under a new name (the model keeps them)")
    ap.add_argument("--name-lessons", type=int, default=2)
    ap.add_argument("--aside", type=int, default=0, help="training scenes set aside from the bootstrap and judged "
                    "(0: judge training scenes, the known classifiers' own; module docstring)")
    ap.add_argument("--folds", default="0,1,2", help="with --aside: the folds (seeds of the scenes set aside)")
    ap.add_argument("--integrate-scale", choices=("on", "off"), default=None, help="a new classifier's prior "
                    "scale integrated out of the readings' evidence (meanings.INTEGRATE_SCALE; default the learner's)")
    ap.add_argument("--boundary", action="store_true", help="with --names: the known classifier alone before the "
                    "lessons, and how many of its wrong objects and of the lessons' objects sit at P 0.3-0.7")
    ap.add_argument("--known-accuracy", action="store_true", help="with --aside: the six known classifiers "
                    "before any lesson on each fold's aside scenes, per object and per scene")
    ap.add_argument("--exclusivity", default="", help="weights of mutual exclusivity to try (default: the learner's)")
    main(ap.parse_args())
