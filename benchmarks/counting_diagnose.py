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
- ``refused``: the strategy refused the problem (``UnsupportedProblem``; nothing selected).

Each ``grounding`` miss is then sorted further by oracles (:func:`oracle_cause`): the gold form
alone grounded with the object classifiers' logits replaced by the truth of the segments (±20),
with the relations' replaced by the truth of every pair it decides, and with both:
``mixture`` (the gold form alone is right: the other readings' mass moved the set),
``objects`` (only the true objects mend it), ``relations`` (only the true relations),
``objects or relations`` (either does), ``objects and relations`` (both are needed), and
``inference`` (not even both: the set selection itself, or pairs too close to call).
A ``parse`` or ``no gold`` miss is tagged with the top form's construction and the constants
it has that the gold form lacks and the other way round.

With ``--verbose`` it prints each wrong statement (sentence, gold, top forms with their prior,
target, selection). Then the learned size relation ``bigger`` on the test scenes: its weights
and bias, its accuracy on the ordered pairs the truth decides, and how far
``P(bigger(a,b)) + P(bigger(b,a))`` is from 1.
With ``--size-pairs`` also where ``bigger`` errs (:func:`size_pairs`): its decided pairs by the
objects' shapes and by their true volume ratio, and how many the measured volume ratio already
orders wrongly.

```bash
.venv/bin/python benchmarks/counting_diagnose.py tc30 --passes 2 --test-per-scene 3   # long
```
"""

from __future__ import annotations

import argparse
import math
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import torch
from _common import add_seed, cli_parser

from gal_ppl.data.io import load_dataset
from gal_ppl.experiments.counting import COUNTING_MSTEPS, prepare_counting, train_counting
from gal_ppl.grounding import GroundingProblem
from gal_ppl.grounding.conjuncts import predict_each_conjunct
from gal_ppl.inference.base import UnsupportedProblem
from gal_ppl.inference.presuppose import predict_nonempty
from gal_ppl.joint import JointModel, UnknownClassifierError, scene_features
from gal_ppl.logic import LogicError, canonical, constants, parse_lf
from gal_ppl.perception.relations import DEFAULT_SIZE_MEASUREMENT, size_pair_feature_names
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


def select(strategy, prob, pred=None, each_conjunct: bool = True) -> set:
    """The protocol's prediction (``gal experiment counting``'s): ``argmax_{G ≠ ∅}``
    (:func:`~gal_ppl.inference.presuppose.predict_nonempty`) and, with ``each_conjunct``, each
    coordination reading's per-conjunct presupposition (:mod:`gal_ppl.grounding.conjuncts`)."""
    nonempty = predict_nonempty(strategy, prob, pred=pred)
    return set(predict_each_conjunct(strategy, prob, nonempty) if each_conjunct else nonempty.selected)


def _gold_alone(model, strategy, sentence, scene, gold, features, each_conjunct: bool = True) -> set | None:
    """The presupposed selection of the gold form as a one-form beam (None: it names a relation
    never learned)."""
    gold_prob = _gold_problem(model, sentence, scene, gold, features)
    return None if gold_prob is None else select(strategy, gold_prob, each_conjunct=each_conjunct)


def _gold_problem(model, sentence, scene, gold, features) -> GroundingProblem | None:
    try:
        return model.problem(sentence, scene, parse=_OneForm(gold), features=features).detach()
    except UnknownClassifierError:
        return None


#: the logit an oracle gives a true (+) or false (-) atom
ORACLE_LOGIT = 20.0


def with_truth(prob: GroundingProblem, scene, objects: bool, relations: bool, known) -> GroundingProblem:
    """``prob`` with the object classifiers' logits (``objects``) and / or the relations' on the
    pairs the truth decides (``relations``) replaced by ``±ORACLE_LOGIT`` from ``scene``'s truth
    (a featurised scene: its segments carry the attributes), for the object classifiers in
    ``known`` (the names some segment of the data has); the others (a word learned under a new
    name) and an undecided pair keep the model's."""
    logits = prob.logits.clone()
    if objects:
        for k, c in enumerate(prob.classifiers):
            if c not in known:
                continue          # no segment has it: a learned name the truth does not use
            logits[:, k] = torch.tensor([ORACLE_LOGIT if o.has(c) else -ORACLE_LOGIT for o in scene.objects],
                                        dtype=logits.dtype)
    rl = prob.relation_logits
    if relations and rl is not None:
        rl = rl.clone()
        ids = scene.object_ids
        for j, r in enumerate(prob.relations):
            for a_i, a in enumerate(ids):
                for b_i, b in enumerate(ids):
                    t = scene.relation_truth(r, a, b) if a_i != b_i else None
                    if t is not None:
                        rl[a_i, b_i, j] = ORACLE_LOGIT if t else -ORACLE_LOGIT
    return GroundingProblem(prob.logical_forms, prob.log_prior, prob.classifiers, logits, prob.object_ids,
                            prob.target, dict(prob.info), list(prob.relations), rl)


def oracle_cause(strategy, gold_prob: GroundingProblem, scene, target: set, known, each_conjunct: bool = True
                 ) -> str:
    """Which truth mends the gold form's selection (module docstring): ``mixture`` is not
    decided here (the caller knows whether the gold form alone is right)."""
    def right(objects, relations) -> bool:
        p = with_truth(gold_prob, scene, objects, relations, known)
        return select(strategy, p, each_conjunct=each_conjunct) == target
    o, r = right(True, False), right(False, True)
    if o and r:
        return "objects or relations"
    if o or r:
        return "objects" if o else "relations"
    return "objects and relations" if right(True, True) else "inference"


def diagnose(run, raw, kinds, verbose: bool = False, each_conjunct: bool = True) -> dict:
    model, data, strategy = run.model, run.data, run.strategy
    causes: dict[str, Counter] = defaultdict(Counter)
    errors: dict[str, dict[str, list]] = {}      # per scene, perception_errors
    groups = [("test", run.test), ("held-out wording", run.held_out)]
    channels = sorted(set(model.bank.channels))
    feats: dict = {}           # each scene's features once, for the statement and its gold form
    known = known_attributes(run)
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
                key = f"{kind} ({label})"
                causes[key]["statements"] += 1
                try:
                    argmax = strategy.predict(prob.detach()) if prob is not None else None
                except UnsupportedProblem:
                    causes[key]["refused"] += 1
                    continue
                selected = select(strategy, prob.detach(), argmax, each_conjunct) if argmax else set()
                if argmax is not None and not argmax.selected:
                    causes[key]["argmax empty"] += 1
                    causes[key]["argmax empty, presupposition right"] += selected == set(ex.target)
                if selected == set(ex.target):
                    continue
                gold = canonical(parse_lf(ex.logical_form))
                forms = list(prob.logical_forms) if prob is not None else []
                rank = next((i for i, z in enumerate(forms) if canonical(z) == gold), None)
                gold_sel = (selected if rank == 0 and len(forms) == 1     # the beam is the gold alone
                            else _gold_alone(model, strategy, ex.sentence, scene, gold, feats[ex.scene],
                                             each_conjunct))
                cause = _cause(raw.scene(ex.scene), gold, forms, rank)
                causes[key][cause] += 1
                if cause == "grounding" and gold_sel == set(ex.target):
                    causes[key]["grounding, gold form alone right"] += 1
                detail = _miss_detail(run, ex, scene, feats[ex.scene], cause, gold, forms, gold_sel, known,
                                      each_conjunct)
                if detail:
                    causes[key][f"{cause}: {detail}"] += 1
                if ex.scene not in errors:
                    errors.update(perception_errors(run, [ex.scene]))
                named = sorted(c for c in constants(gold) if errors[ex.scene].get(c))
                for c in named:          # the form's classifiers that err somewhere on the scene
                    causes[key][f"{cause}, {c} wrong on the scene"] += 1
                if verbose:
                    _print_miss(key, ex, prob, f"{cause} ({detail}), gold rank {rank}", gold, selected, gold_sel,
                                {c: errors[ex.scene][c] for c in named})
    return {k: dict(v) for k, v in causes.items()}


def _cause(truth_scene, gold, forms, rank) -> str:
    """``no gold``, ``parse`` (the top form means another set on the truth) or ``grounding``."""
    if rank is None:
        return "no gold"
    try:
        top_truth = target_of(str(forms[0]), truth_scene)
    except LogicError:      # the top form reads a learned relation the truth does not name
        return "parse"
    return "parse" if top_truth != target_of(str(gold), truth_scene) else "grounding"


def _print_miss(key, ex, prob, why, gold, selected, gold_sel, errors) -> None:
    forms = list(prob.logical_forms) if prob is not None else []
    prior = torch.softmax(prob.log_prior, 0).tolist() if prob is not None else []
    alone = sorted(gold_sel) if gold_sel is not None else "(unknown classifier)"
    print(f"\n[{key}] {ex.sentence!r} scene {ex.scene}: {why}")
    print(f"  gold  {gold}")
    for z, p in list(zip(forms, prior))[:3]:
        print(f"  {p:.3f} {z}")
    print(f"  target {sorted(ex.target)} selected {sorted(selected)} gold alone {alone}")
    print(f"  its classifiers' errors on the scene {errors}")


def _miss_detail(run, ex, scene, features, cause, gold, forms, gold_sel, known, each_conjunct) -> str:
    """A wrong statement's cause in detail (module docstring): for ``grounding``, ``mixture`` or
    the oracle's answer; for a wrong top form, its construction and constants against the gold's."""
    if cause == "grounding":
        if gold_sel == set(ex.target):
            return "mixture"
        gold_prob = _gold_problem(run.model, ex.sentence, scene, gold, features)
        return "" if gold_prob is None else oracle_cause(run.strategy, gold_prob, scene, set(ex.target), known,
                                                         each_conjunct)
    if not forms:
        return "no reading"
    top = canonical(forms[0])
    extra, lacks = sorted(constants(top) - constants(gold)), sorted(constants(gold) - constants(top))
    return f"top {construction_of(str(top))}, +{','.join(extra)} -{','.join(lacks)}"


def known_attributes(run) -> set[str]:
    """The bank's object classifiers whose name some segment of the data has as its truth."""
    bank = run.model.bank
    return {c for sc in run.data.scenes.values() for o in sc.objects for c in bank.names if o.has(c)}


def perception_errors(run, scenes) -> dict[str, dict[str, list]]:
    """Per scene, every decision of a named classifier that the truth contradicts at 0.5:
    ``{scene: {classifier: [segment id or (a, b), ...]}}``, on the featurised scene (its
    segments carry the truth). The object classifiers (the bank's non-pair rows whose name the
    truth uses) on every segment; the relations the scene's truth names on every ordered pair it
    decides (``relation_truth`` not None)."""
    model, data = run.model, run.data
    bank = model.bank
    pair_chs = set(data.pair_channels()) | {"relation"}
    used = known_attributes(run)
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


#: bins of the true ``|log(V_a / V_b)|`` of a decided ``bigger`` pair (its lower ends; a pair
#: is decided from ``log 1.5 = 0.405`` on)
SIZE_BINS = (0.405, 0.7, 1.0, 1.5)


def size_pairs(run, raw) -> dict:
    """Where ``bigger`` errs on the test scenes: each decided unordered pair ``{a, b}`` (the truth
    orders it; antisymmetric, so one decision) counted by its shapes, by the bin of its true
    ``|log V_a / V_b|`` (:data:`SIZE_BINS`) and by whether the measured ``log_volume_ratio``
    feature already orders it wrongly (``feature wrong``: the perception's boxes, not the weights).
    ``{"pairs": {shapes: [wrong, decided]}, "bins": {bin: [wrong, decided]}, "feature wrong":
    [wrong decisions among them, pairs whose feature sign is wrong], "wrong": [(scene, a, b,
    "shape of a>shape of b", P(bigger(a, b)), true log ratio, measured), ...]}`` (``a`` the bigger)."""
    model, data = run.model, run.data
    if SIZE_RELATION not in model.bank.channel_of:
        return {}
    ch = model.bank.channel_of[SIZE_RELATION]
    done = (data.config or {}).get("perception")
    measured = done.get("size_measurement") if isinstance(done, dict) else None
    col = size_pair_feature_names(measured or DEFAULT_SIZE_MEASUREMENT).index("log_volume_ratio")
    by_shape: dict = defaultdict(lambda: [0, 0])
    by_bin: dict = defaultdict(lambda: [0, 0])
    feature_wrong = [0, 0]
    wrong = []
    for sid in sorted({e.scene for e in run.test}):
        scene, truth = data.scene(sid), raw.scene(sid)
        if ch not in scene.pair_features:
            continue
        feats = torch.as_tensor(scene.pair_features[ch])
        with torch.no_grad():
            p = torch.sigmoid(model.bank.relation_logits(feats, [SIZE_RELATION], channel=ch))[:, :, 0]
        true = scene.relations.get(SIZE_RELATION, frozenset())
        size = {o.id: o.info["size"] for o in truth.objects}         # a segment's object: info["gt"]
        vol = {o.id: float(np.prod(size[g])) for o in scene.objects if (g := o.info.get("gt", o.id)) in size}
        shape = {o.id: o.attributes.get("shape", "?") for o in scene.objects}
        ids = scene.object_ids
        for i, a in enumerate(ids):
            for j, b in enumerate(ids):
                if (a, b) not in true or a not in vol or b not in vol:   # decided, once: a bigger
                    continue
                ratio, measured = math.log(vol[a] / vol[b]), float(feats[i, j, col])
                is_wrong = float(p[i, j]) <= 0.5
                key = "/".join(sorted((shape[a], shape[b])))
                bin_ = max(lo for lo in SIZE_BINS if ratio >= lo - 1e-9)
                for d in (by_shape[key], by_bin[f">= {bin_}"]):
                    d[0] += is_wrong
                    d[1] += 1
                if measured <= 0:
                    feature_wrong[0] += is_wrong
                    feature_wrong[1] += 1
                if is_wrong:
                    wrong.append((sid, a, b, f"{shape[a]}>{shape[b]}", round(float(p[i, j]), 3), round(ratio, 3),
                                  round(measured, 3)))
    return {"pairs": dict(sorted(by_shape.items())), "bins": dict(sorted(by_bin.items())),
            "feature wrong": feature_wrong, "wrong": wrong}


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
    ap.add_argument("--anchor-relations", type=float, metavar="LAMBDA",
                    help="keep the supervised start's relation classifiers near their fit during EM "
                    "(AnchoredSGD's strength; inf: fixed); off by default")
    ap.add_argument("--free-bias", action="store_true",
                    help="with --anchor-relations: anchor the relations' weights only, their biases take "
                    "the paper's step")
    ap.add_argument("--unsure-false", action="store_true",
                    help="fit the supervised start's relations with the too-close-to-call pairs labelled 0")
    ap.add_argument("--replay-relations", choices=("data", "laplace"),
                    help="keep the supervised start's labelled pairs in its relations' M-steps (ReplaySGD); "
                    "off by default")
    ap.add_argument("--replay-objects", action=argparse.BooleanOptionalAction, default=True,
                    help="keep the supervised start's labelled objects in its object classifiers' M-steps "
                    "(ReplaySGD, as gal experiment counting; on by default, --no-replay-objects: the paper's step)")
    ap.add_argument("--replay-weight", type=float, default=1.0, metavar="LAMBDA",
                    help="with --replay-relations or --replay-objects: copies of the labelled data's objective "
                    "per pass (default 1)")
    ap.add_argument("--save", metavar="DIR", help="write the trained model folder there")
    ap.add_argument("--load", metavar="DIR", help="a model folder written by --save on the same data and "
                    "arguments: no training")
    ap.add_argument("--size-pairs", action="store_true",
                    help="also print where bigger errs on the test scenes: by shapes, true size ratio, and "
                    "whether the measured volume ratio already orders the pair wrongly")
    ap.add_argument("--no-each-conjunct", dest="each_conjunct", action="store_false",
                    help="predict without each coordination reading's per-conjunct presupposition (the "
                    "protocol's prediction until 2026-12-23)")
    args = ap.parse_args()
    path = Path(args.data).expanduser().absolute()
    run = prepare_counting(path, passes=args.passes, seed=args.seed, untrained=args.untrained,
                           held_out_per_scene=args.held_out_per_scene, test_per_scene=args.test_per_scene,
                           label_sizes=args.label_sizes, unsure_false=args.unsure_false)
    if args.load:
        run.model = JointModel.load(args.load)
    else:
        train_counting(run, mstep=args.mstep, anchor_relations=args.anchor_relations,
                       anchor_bias=not args.free_bias, replay_relations=args.replay_relations,
                       replay_weight=args.replay_weight, replay_objects=args.replay_objects)
    if args.save:
        run.model.save(args.save)
    raw = load_dataset(path)
    causes = diagnose(run, raw, set(args.kinds), verbose=args.verbose, each_conjunct=args.each_conjunct)
    for key, c in sorted(causes.items()):
        print(key, c)
    print("bigger:", size_report(run))
    if args.size_pairs:
        print("bigger's errors:", size_pairs(run, raw))
    print("classifiers on the test scenes:", object_report(run))


if __name__ == "__main__":
    main()
