"""Why a ``toys-counting`` test statement is wrong, per construction (issue 25).

Runs the protocol of ``gal experiment counting`` (:func:`gal_ppl.experiments.counting.prepare_counting`
and :func:`~gal_ppl.experiments.counting.train_counting`, the same split, parser and EM), then
for every wrong test statement of the constructions asked for sorts the cause into one of:

- ``no gold``: the gold form is not in the beam;
- ``parse``: the top form's truth on the scene is not the target (the parser picked another
  reading, and the gold one is in the beam at the rank printed);
(The selection is the prediction under the existence presupposition, the best non-empty set,
as ``gal experiment counting`` predicts; ``argmax empty`` counts the statements whose plain
argmax was empty.)

- ``grounding``: the top form means the target on the scene's truth, but the classifiers'
  selection differs; the gold form alone (as a one-form beam) is grounded too, to tell a beam
  mixture's fault from the classifiers'.

With ``--verbose`` it prints each wrong statement (sentence, gold, top forms with their prior,
target, selection). Then the learned size relation ``bigger`` on the test scenes: its weights
and bias, its accuracy on the ordered pairs the truth decides, and how far
``P(bigger(a,b)) + P(bigger(b,a))`` is from 1.

```bash
.venv/bin/python benchmarks/counting_diagnose.py tc30 --passes 2 --test-per-scene 3   # long
```
"""

from __future__ import annotations

from collections import Counter, defaultdict
from pathlib import Path

import torch
from _common import add_seed, cli_parser

from gal_ppl.data.io import load_dataset
from gal_ppl.experiments.counting import COUNTING_MSTEPS, prepare_counting, train_counting
from gal_ppl.inference.presuppose import predict_nonempty
from gal_ppl.joint import JointModel, UnknownClassifierError, scene_features
from gal_ppl.logic import LogicError, canonical, constants, parse_lf
from gal_ppl.synth.counting import construction_of
from gal_ppl.synth.relational import target_of
from gal_ppl.synth.relations import SIZE_RELATION

KINDS = ("other", "between", "superlative", "comparison", "size_superlative")


class _OneForm:
    """A one-form beam with the interface :meth:`gal_ppl.joint.JointModel.problem` reads."""

    def __init__(self, form):
        self.logical_forms = [form]
        self.skipped: list = []

    def log_probs(self) -> torch.Tensor:
        return torch.zeros(1, dtype=torch.float64)


def _gold_alone(model, strategy, sentence, scene, gold, features) -> set | None:
    """The presupposed selection of the gold form as a one-form beam (None: it names a relation
    never learned)."""
    try:
        gold_prob = model.problem(sentence, scene, parse=_OneForm(gold), features=features)
    except UnknownClassifierError:
        return None
    return set(predict_nonempty(strategy, gold_prob.detach()).selected)


def diagnose(run, raw, kinds, verbose: bool = False) -> dict:
    model, data, strategy = run.model, run.data, run.strategy
    causes: dict[str, Counter] = defaultdict(Counter)
    errors: dict[str, dict[str, list]] = {}      # per scene, perception_errors
    groups = [("test", run.test), ("held-out wording", run.held_out)]
    channels = sorted(set(model.bank.channels))
    feats: dict = {}           # each scene's features once, for the statement and its gold form
    with torch.no_grad():
        for label, examples in groups:
            for ex in examples:
                kind = construction_of(ex.logical_form)
                if kind not in kinds:
                    continue
                scene = data.scene(ex.scene)
                if ex.scene not in feats:
                    feats[ex.scene] = scene_features(scene, channels)
                prob = model.problem(ex.sentence, scene, features=feats[ex.scene])
                argmax = strategy.predict(prob.detach()) if prob is not None else None
                selected = set(predict_nonempty(strategy, prob.detach(), pred=argmax).selected) if argmax else set()
                key = f"{kind} ({label})"
                causes[key]["statements"] += 1
                if argmax is not None and not argmax.selected:
                    causes[key]["argmax empty"] += 1
                    causes[key]["argmax empty, presupposition right"] += selected == set(ex.target)
                if selected == set(ex.target):
                    continue
                gold = canonical(parse_lf(ex.logical_form))
                forms = list(prob.logical_forms) if prob is not None else []
                rank = next((i for i, z in enumerate(forms) if canonical(z) == gold), None)
                truth_scene = raw.scene(ex.scene)
                gold_truth = target_of(str(gold), truth_scene)
                try:
                    top_truth = target_of(str(forms[0]), truth_scene) if forms else None
                except LogicError:      # the top form reads a learned relation the truth does not name
                    top_truth = None
                gold_sel = (selected if rank == 0 and len(forms) == 1     # the beam is the gold alone
                            else _gold_alone(model, strategy, ex.sentence, scene, gold, feats[ex.scene]))
                if rank is None:
                    cause = "no gold"
                elif top_truth != gold_truth:
                    cause = "parse"
                else:
                    cause = "grounding"
                causes[key][cause] += 1
                if cause == "grounding" and gold_sel == set(ex.target):
                    causes[key]["grounding, gold form alone right"] += 1
                if ex.scene not in errors:
                    errors.update(perception_errors(run, [ex.scene]))
                named = sorted(c for c in constants(gold) if errors[ex.scene].get(c))
                for c in named:          # the form's classifiers that err somewhere on the scene
                    causes[key][f"{cause}, {c} wrong on the scene"] += 1
                if verbose:
                    prior = torch.softmax(prob.log_prior, 0).tolist() if prob is not None else []
                    alone = sorted(gold_sel) if gold_sel is not None else "(unknown classifier)"
                    print(f"\n[{key}] {ex.sentence!r} scene {ex.scene}: {cause}, gold rank {rank}")
                    print(f"  gold  {gold}")
                    for z, p in list(zip(forms, prior))[:3]:
                        print(f"  {p:.3f} {z}")
                    print(f"  target {sorted(ex.target)} selected {sorted(selected)} gold alone {alone}")
                    print(f"  its classifiers' errors on the scene {({c: errors[ex.scene][c] for c in named})}")
    return {k: dict(v) for k, v in causes.items()}


def perception_errors(run, scenes) -> dict[str, dict[str, list]]:
    """Per scene, every decision of a named classifier that the truth contradicts at 0.5:
    ``{scene: {classifier: [segment id or (a, b), ...]}}``, on the featurised scene (its
    segments carry the truth). The object classifiers (the bank's non-pair rows whose name the
    truth uses) on every segment; the relations the scene's truth names on every ordered pair it
    decides (``relation_truth`` not None)."""
    model, data = run.model, run.data
    bank = model.bank
    pair_chs = set(data.pair_channels()) | {"relation"}
    used = {c for sc in data.scenes.values() for o in sc.objects for c in bank.names if o.has(c)}
    names = [c for c in bank.names if bank.channel_of[c] not in pair_chs and c in used]
    out: dict[str, dict[str, list]] = {}
    for sid in scenes:
        scene = truth = data.scene(sid)
        wrong: dict[str, list] = defaultdict(list)
        chs = sorted({bank.channel_of[c] for c in names})
        with torch.no_grad():
            p = bank.probs(scene_features(scene, chs), names) if names else torch.zeros(0, 0)
        for i, o in enumerate(scene.objects):
            for k, c in enumerate(names):
                if (float(p[i, k]) > 0.5) != o.has(c):
                    wrong[c].append(o.id)
        ids = scene.object_ids
        for r in sorted(truth.relations):
            if r not in bank.channel_of:
                continue
            ch = bank.channel_of[r]
            if ch not in scene.pair_features:
                continue
            with torch.no_grad():
                pr = torch.sigmoid(bank.relation_logits(torch.as_tensor(scene.pair_features[ch]), [r],
                                                        channel=ch))[:, :, 0]
            for i, a in enumerate(ids):
                for j, b in enumerate(ids):
                    t = truth.relation_truth(r, a, b) if i != j else None
                    if t is not None and (float(pr[i, j]) > 0.5) != t:
                        wrong[r].append((a, b))
        out[sid] = dict(wrong)
    return out


def object_report(run) -> dict:
    """The classifiers' accuracy on the test scenes (:func:`perception_errors`): per classifier
    its wrong decisions and the decisions made (objects, or decided pairs for a relation)."""
    scenes = sorted({e.scene for e in run.test})
    errors = perception_errors(run, scenes)
    wrong: Counter = Counter()
    for per in errors.values():
        for c, items in per.items():
            wrong[c] += len(items)
    n_objects = sum(len(run.data.scene(s).objects) for s in scenes)
    return {"scenes": len(scenes), "objects": n_objects, "wrong": dict(sorted(wrong.items())),
            "scenes_with_an_object_error": sum(any(not isinstance(x, tuple) for v in per.values() for x in v)
                                               for per in errors.values())}


def size_report(run) -> dict:
    """``bigger`` on the test scenes: weights, bias, accuracy on decided pairs, converse gap."""
    model, data = run.model, run.data
    if SIZE_RELATION not in model.bank.channel_of:
        return {}
    ch = model.bank.channel_of[SIZE_RELATION]
    scenes = sorted({e.scene for e in run.test})
    right = decided = 0
    gap = []
    undecided = []
    for sid in scenes:
        scene = data.scene(sid)
        if ch not in scene.pair_features:
            continue
        truth = scene.relations.get(SIZE_RELATION, frozenset())
        with torch.no_grad():
            p = torch.sigmoid(model.bank.relation_logits(torch.as_tensor(scene.pair_features[ch]),
                                                         [SIZE_RELATION], channel=ch))[:, :, 0]
        ids = scene.object_ids
        for i, a in enumerate(ids):
            for j, b in enumerate(ids):
                if i >= j:
                    continue
                gap.append(abs(float(p[i, j] + p[j, i]) - 1))
                if (a, b) in truth or (b, a) in truth:
                    decided += 1
                    right += int((float(p[i, j]) > 0.5) == ((a, b) in truth))
                else:
                    undecided.append(float(p[i, j]))
    return {"weight": model.bank.weight_[SIZE_RELATION].detach().tolist(),
            "bias": float(model.bank.bias_[SIZE_RELATION].detach()),
            "decided_pairs": decided, "accuracy": right / max(decided, 1),
            "mean_converse_gap": sum(gap) / max(len(gap), 1), "undecided_pairs": len(undecided)}


def main() -> None:
    ap = cli_parser(__doc__)
    ap.add_argument("data", help="a toys-counting dataset folder")
    ap.add_argument("--passes", type=int, default=2)
    add_seed(ap)
    ap.add_argument("--test-per-scene", type=int, default=3)
    ap.add_argument("--held-out-per-scene", type=int, default=3)
    ap.add_argument("--untrained", nargs="*", default=["between"])
    ap.add_argument("--kinds", nargs="*", default=list(KINDS))
    ap.add_argument("--label-sizes", action="store_true")
    ap.add_argument("--verbose", action="store_true")
    ap.add_argument("--mstep", choices=COUNTING_MSTEPS, default="sgd", help="the learner's M-steps")
    ap.add_argument("--save", metavar="DIR", help="write the trained model folder there")
    ap.add_argument("--load", metavar="DIR", help="a model folder written by --save on the same data and "
                    "arguments: no training")
    args = ap.parse_args()
    path = Path(args.data).expanduser().absolute()
    run = prepare_counting(path, passes=args.passes, seed=args.seed, untrained=args.untrained,
                           held_out_per_scene=args.held_out_per_scene, test_per_scene=args.test_per_scene,
                           label_sizes=args.label_sizes)
    if args.load:
        run.model = JointModel.load(args.load)
    else:
        train_counting(run, mstep=args.mstep)
    if args.save:
        run.model.save(args.save)
    raw = load_dataset(path)
    for key, c in sorted(diagnose(run, raw, set(args.kinds), verbose=args.verbose).items()):
        print(key, c)
    print("bigger:", size_report(run))
    print("classifiers on the test scenes:", object_report(run))


if __name__ == "__main__":
    main()
