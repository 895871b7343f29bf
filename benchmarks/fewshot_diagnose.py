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
    from gal_ppl.learning import fewshot  # noqa: PLC0415  torch off the --help path

    fewshot.PRIOR_SHAPES["color"] = args.colour_prior
    print(f"background {args.background}, mixture {mixture_options(args)}")
    for w in [float(v) for v in args.exclusivity.split(",") if v] or [fewshot.EXCLUSIVITY]:
        for r in [float(v) for v in args.balance.split(",") if v] or [fewshot.POSITIVE_BALANCE]:
            for as_data in [v == "data" for v in args.exclusive_as.split(",") if v] or [fewshot.EXCLUSIVE_DATA]:
                fewshot.EXCLUSIVITY, fewshot.POSITIVE_BALANCE, fewshot.EXCLUSIVE_DATA = w, r, as_data
                print(f"mutual exclusivity weight {w:g} (as {'data' if as_data else 'prior'}), positive balance {r:g}")
                diagnose(args)


def diagnose(args) -> None:
    import torch  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    torch.set_num_threads(1)
    from gal_ppl.experiments.splits import INITIAL, paper_split  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.joint import scene_features  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.serve import TeachingSession  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    root, data = toys_data(args)
    means = []
    cases = [(a, False) for a in args.attributes.split(",") if a] + [(a, True) for a in args.names.split(",") if a]
    for attr, as_name in cases:
        n = args.name_lessons if as_name else args.colour_lessons if attr in COLOURS else args.shape_lessons
        # a new name for a known attribute: the model keeps it (issue 23's third case)
        known = tuple(INITIAL) if as_name else tuple(k for k in INITIAL if k != attr)
        split = paper_split(data, seed=0, initial=known)
        pool = eligible_scenes(data, split.train_scenes, attr, known)
        ch = data.attributes[attr]
        right = alone = total = fp = fn = 0
        fp_of: collections.Counter = collections.Counter()
        tops: collections.Counter = collections.Counter()
        for d in range(args.draws):
            lessons, val = validation_draw(data, split, pool, attr, n, d, args.judge)
            model = with_background(model_for(root, data, 0, known), data, split, background_channels(args))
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
        print(f"{label:>16}: selection right {100.0 * right / total:5.1f}%, new classifier alone "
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
    ap.add_argument("--exclusivity", default="", help="weights of mutual exclusivity to try (default: the learner's)")
    main(ap.parse_args())
