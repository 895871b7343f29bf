"""The relations protocol on ``toys-counting``, reported per construction (issue 25, items 5-6).

As :mod:`gal_ppl.experiments.relations` (supervised start on the training examples about the
``initial`` attributes, online EM from pointing, scores on unseen scenes), with two changes:

- no construction is labelled: an example whose form counts, coordinates, compares or uses
  "other"/"between" (:func:`gal_ppl.synth.counting.construction_of`) never joins the supervised
  start, however known its words; it is a pointing example (``G`` only) in training;
- the parser gets the built-in closed-class entries (:func:`gal_ppl.ccg.closed_class.add_closed_class`)
  after its supervised start, and the bank a fresh classifier for the size relation ``bigger``
  they read (:func:`gal_ppl.ccg.closed_class.add_closed_class_classifiers`): no labelled pair
  trains it, online EM learns it from the comparisons' pointing alone;
- constructions named in ``untrained`` are left out of the EM passes (they are still tested):
  for "between", whose E-step goes to MC-SAT (the exact planner's cost for its two coupled
  existentials is beyond ``max_cost`` past 4 objects), at tens of seconds a statement;
- the object classifiers of the supervised start (the colours and shapes) keep its labelled
  objects in every M-step (semi-supervised EM, :func:`replay_mstep`; ``replay_objects=False``
  is the paper's step, the protocol until docs/experiments.md section "(87)"): EM from
  pointing alone added object errors to the start's, which the counts, the coordinations
  and the comparisons pay for.

Besides the benchmark's own test statements (``joint``), every test scene is described again
in the held-out wordings (:func:`gal_ppl.synth.counting.held_out_examples`, written apart from
the generator's frames; ``held_out_per_scene`` of them per scene, seeded by ``seed`` and the
scene's position, drawn on the scene's truth and featurised with the benchmark's examples so
that their targets name the segments), scored separately (``held_out_phrasing``); the size
comparisons in theirs (:data:`gal_ppl.synth.counting.HELD_OUT_COMPARISON_FRAMES`, ``max(1,
held_out_per_scene // 2)`` per scene, a stream of their own) beside them.

With ``test_per_scene`` > 0, every test scene also gets up to that many more statements of each
construction in the generator's own wording (:func:`gal_ppl.synth.counting.construction_examples`, the kinds
in turn, forms the scene's examples already have skipped, seeded by ``seed`` and the scene's
position), scored with the benchmark's test statements in ``joint`` and ``language_only``: the
benchmark keeps its realistic share of constructions (about a fifth) for training, while each
construction gets enough test statements for its share to mean something. They are never
trained on; ``test_extra`` counts them.

Every test example is scored per construction (``plain``, ``relational``, ``negated`` and
the constructions of ``gal_ppl.synth.counting.CONSTRUCTIONS``): micro P/R/F1, the exact-set
share, and how many had **no reading** (an empty beam), whose inference was **refused** (the
strategy raised UnsupportedProblem; nothing selected) and whose selection was **empty**.
"""

from __future__ import annotations

import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import torch

from gal_ppl.bootstrap import bootstrap
from gal_ppl.ccg.closed_class import add_closed_class, add_closed_class_classifiers
from gal_ppl.data.io import load_dataset
from gal_ppl.evaluation import score_selections
from gal_ppl.experiments.relations import DEFAULT_INITIAL, RelationsConfig, relation_split, scene_folds
from gal_ppl.grounding.selection import predict_selection
from gal_ppl.inference import get_strategy
from gal_ppl.inference.base import UnsupportedProblem
from gal_ppl.joint import scene_features
from gal_ppl.learning import OnlineEM
from gal_ppl.logic import canonical, parse_lf
from gal_ppl.perception import featurize_dataset
from gal_ppl.perception.relations import DEFAULT_SIZE_MEASUREMENT, SIZE_CHANNEL, size_pair_feature_names
from gal_ppl.synth.counting import (
    HELD_OUT_COMPARISON_FRAMES,
    construction_examples,
    construction_of,
    held_out_examples,
)
from gal_ppl.synth.relations import SIZE_RELATION

__all__ = ["COUNTING_MSTEPS", "SIZE_CONSTRUCTIONS", "CountingRun", "SizeStart", "counting_msteps",
           "evaluate_by_construction", "exact_size_hits", "prepare_counting", "replay_mstep", "run_counting",
           "size_block_width", "size_examples", "size_start", "summary_table", "supervised_objects",
           "supervised_relations", "train_counting"]

#: the constructions that read the learned ``bigger`` relation
SIZE_CONSTRUCTIONS = ("comparison", "size_superlative")


def size_examples(raw, per_scene: int = 3) -> list:
    """``per_scene`` constructed size statements (:data:`SIZE_CONSTRUCTIONS` only) for every
    scene of ``raw``, scene ``i`` drawn from ``default_rng([7, i])`` (ids from ``10 * i``)."""
    return [e for i, sid in enumerate(sorted(raw.scenes))
            for e in construction_examples(np.random.default_rng([7, i]), raw.scene(sid), per_scene,
                                           first_index=10 * i, only=SIZE_CONSTRUCTIONS)]


def size_block_width(data) -> int:
    """The width of the featurised ``data``'s ``size`` pair block, which a new ``bigger``'s
    weights must match: as its scenes have it (4 columns of the default ``"table-box"``
    measurement, 3 of ``"completed-obb"``, which ``gal generate`` records for ``toys-counting``,
    17 of ``"table-box-shape"``, docs/relations.md "Size"), else as
    ``config["perception"]`` records the measurement (the default where it records none)."""
    for sid in sorted(data.scenes):
        block = data.scene(sid).pair_features.get(SIZE_CHANNEL)
        if block is not None:
            return int(np.shape(block)[-1])
    done = (data.config or {}).get("perception")
    measured = done.get("size_measurement") if isinstance(done, dict) else None
    return len(size_pair_feature_names(measured or DEFAULT_SIZE_MEASUREMENT))


@dataclass
class SizeStart:
    """A model that labelled no size, ready to learn ``bigger`` from pointing (:func:`size_start`):
    ``sized`` every size statement of the data, ``test`` those of ``test_scenes`` whose top parse is
    the gold form (what is left to get right there is the learned relation), ``added`` what
    :func:`~gal_ppl.ccg.closed_class.add_closed_class_classifiers` added."""

    model: Any
    strategy: Any
    test_scenes: set
    sized: list
    test: list
    added: list


def size_start(data, test_scenes: set, seed: int = 0, inference: str = "auto") -> SizeStart:
    """The size-learning start of ``tests/test_counting_size.py`` and
    ``benchmarks/counting_size_learn.py``: a supervised start on the plain, relational and
    negated statements of the scenes outside ``test_scenes`` (no size labelled), the built-in
    closed-class entries and a fresh ``bigger`` on the ``size`` pair block (zero weights)."""
    sized = [e for e in data.examples if construction_of(e.logical_form) in SIZE_CONSTRUCTIONS]
    init = [e for e in data.examples if e.scene not in test_scenes and set(e.attributes) <= set(DEFAULT_INITIAL)
            and construction_of(e.logical_form) in ("plain", "relational", "negated")]
    model = bootstrap(data, list(DEFAULT_INITIAL), examples=init, seed=seed)
    add_closed_class(model.parser)
    added = add_closed_class_classifiers(model.bank, {"bigger": (SIZE_CHANNEL, size_block_width(data))})
    test = [e for e in sized if e.scene in test_scenes
            and model.parser.parse(e.sentence).logical_forms[:1] == [canonical(parse_lf(e.logical_form))]]
    return SizeStart(model, get_strategy(inference), set(test_scenes), sized, test, added)


def exact_size_hits(start: SizeStart, data) -> int:
    """How many of ``start.test`` the model selects exactly now."""
    hits = 0
    for e in start.test:
        sel = start.model.select(e.sentence, data.scene(e.scene), start.strategy)
        hits += sel is not None and set(sel.selected) == set(e.target)
    return hits


def evaluate_by_construction(model, data, strategy, examples: Sequence, presuppose: bool = False,
                             each_conjunct: bool = True) -> dict[str, Any]:
    """Per construction of the gold form: ``{"f1", "precision", "recall", "exact_set", "examples",
    "no_reading", "refused", "empty"}``, and ``"all"`` pooled. ``empty`` counts the argmax
    selections that are empty. With ``presuppose`` the scores are those of the prediction under
    the existence presupposition (``argmax_{G ≠ ∅}``, :func:`gal_ppl.inference.presuppose.predict_nonempty`;
    with ``each_conjunct`` also each coordination reading's per-conjunct presupposition,
    :func:`gal_ppl.grounding.conjuncts.predict_each_conjunct`) and ``argmax_f1`` /
    ``argmax_exact_set`` those of the plain argmax (``∅`` allowed), the same run's."""
    channels = sorted(set(model.bank.channels))
    cache: dict = {}
    rows = defaultdict(list)
    with torch.no_grad():
        for ex in examples:
            kind = construction_of(ex.logical_form) if ex.logical_form else "unknown"
            scene = data.scene(ex.scene)
            if ex.scene not in cache:
                cache[ex.scene] = scene_features(scene, channels)
            prob = model.problem(ex.sentence, scene, features=cache[ex.scene])
            status, selected, argmax = "ok", [], []
            if prob is None:
                status = "no_reading"
            else:
                try:
                    pred = strategy.predict(prob.detach())
                    argmax = list(pred.selected)
                    selected = list(predict_selection(strategy, prob.detach(), presuppose, each_conjunct,
                                                      pred=pred).selected)
                except UnsupportedProblem:
                    status = "refused"
            rows[kind].append((selected, list(ex.target), status, argmax))
            rows["all"].append(rows[kind][-1])
    out = {}
    for kind, rs in rows.items():
        sc = score_selections((s, t) for s, t, _, _ in rs)
        out[kind] = {"precision": sc.precision, "recall": sc.recall, "f1": sc.f1,
                     "exact_set": sum(set(s) == set(t) for s, t, _, _ in rs) / len(rs), "examples": len(rs),
                     "no_reading": sum(st == "no_reading" for _, _, st, _ in rs),
                     "refused": sum(st == "refused" for _, _, st, _ in rs),
                     "empty": sum(st == "ok" and not a for _, _, st, a in rs)}
        if presuppose:
            plain = score_selections((a, t) for _, t, _, a in rs)
            out[kind].update({"argmax_f1": plain.f1,
                              "argmax_exact_set": sum(set(a) == set(t) for _, t, _, a in rs) / len(rs)})
    return out


@dataclass
class CountingRun:
    """What :func:`prepare_counting` sets up: the featurised data, the bootstrapped model with
    the closed-class entries and the fresh size classifier, the strategy, and the examples of
    each role (``init`` supervised, ``train`` pointing, ``test`` with the extra statements,
    ``held_out`` the held-out wordings of the test scenes, ``skipped`` left out of EM)."""

    data: Any
    model: Any
    strategy: Any
    init: list
    train: list
    test: list
    test_extra: list
    held_out: list
    skipped: list
    sized: list
    config: Any


def prepare_counting(path, passes: int = 3, seed: int = 0, inference: str = "auto", test_fraction: float = 0.3,
                     progress: bool = False, untrained: Sequence[str] = (), held_out_per_scene: int = 3,
                     test_per_scene: int = 0, label_sizes: bool = False, l2: float | None = None,
                     unsure_false: bool = False) -> CountingRun:
    """Everything of :func:`run_counting` before its EM passes (arguments as there; ``l2``: the
    supervised start's classifier regularisation, None: :func:`gal_ppl.bootstrap.bootstrap`'s default;
    ``unsure_false``: an opt-in, the supervised start's relations fitted with the too-close-to-call
    pairs labelled 0, :func:`gal_ppl.bootstrap.relation_training_set`)."""
    raw = load_dataset(path)
    # the held-out wordings about every scene (drawn on its truth), featurised with the rest so
    # that their targets name the segments; only the test scenes' are used, never in training
    drawn = [e for i, sid in enumerate(sorted(raw.scenes))
             for e in held_out_examples(np.random.default_rng([seed, i]), raw.scene(sid),
                                        held_out_per_scene, first_index=held_out_per_scene * i)]
    k_size = max(1, held_out_per_scene // 2)
    drawn += [e for i, sid in enumerate(sorted(raw.scenes)) if SIZE_RELATION in raw.scene(sid).relations
              for e in held_out_examples(np.random.default_rng([seed, i, 2]), raw.scene(sid), k_size,
                                         first_index=k_size * i, frames=HELD_OUT_COMPARISON_FRAMES, prefix="hc")]
    forms: dict = defaultdict(set)
    for e in raw.examples:
        forms[e.scene].add(e.logical_form)
    extra = [e for i, sid in enumerate(sorted(raw.scenes))
             for e in construction_examples(np.random.default_rng([seed, i, 1]), raw.scene(sid), test_per_scene,
                                            first_index=test_per_scene * i, exclude=frozenset(forms[sid]))
             ] if test_per_scene > 0 else []
    data = featurize_dataset(replace(raw, examples=list(raw.examples) + drawn + extra), progress=progress)
    held_ids, extra_ids = {e.id for e in drawn}, {e.id for e in extra}
    held_all = [e for e in data.examples if e.id in held_ids]
    extra_all = [e for e in data.examples if e.id in extra_ids]
    data = replace(data, examples=[e for e in data.examples if e.id not in held_ids | extra_ids])
    cfg = RelationsConfig(data=str(path), passes=passes, seed=seed, inference=inference,
                          test_fraction=test_fraction)
    (test_scenes,), _ = scene_folds(data, cfg)
    initial = list(DEFAULT_INITIAL) + ([SIZE_RELATION] if label_sizes else [])
    init, train, test = relation_split(data, initial, test_scenes)
    plainish = ("plain", "relational", "negated")
    moved = [e for e in init if construction_of(e.logical_form) not in plainish]
    init = [e for e in init if construction_of(e.logical_form) in plainish]
    train = train + moved
    skipped = [e for e in train + init if construction_of(e.logical_form) in set(untrained)]
    train = [e for e in train if e not in skipped]
    held_out = [e for e in held_all if e.scene in test_scenes]
    test_extra = [e for e in extra_all if e.scene in test_scenes]
    test = list(test) + test_extra
    strategy = get_strategy(inference)
    model = bootstrap(data, initial, examples=init, beam=cfg.beam, seed=seed, unsure_false=unsure_false,
                      **({} if l2 is None else {"l2": l2}))
    add_closed_class(model.parser)
    size_block = {SIZE_RELATION: (SIZE_CHANNEL, size_block_width(data))} if SIZE_CHANNEL in data.channels else {}
    sized = add_closed_class_classifiers(model.bank, size_block)
    return CountingRun(data=data, model=model, strategy=strategy, init=init, train=train, test=test,
                       test_extra=test_extra, held_out=held_out, skipped=skipped, sized=sized, config=cfg)


#: the M-steps :func:`train_counting` names: ``sgd`` (the paper's step) and ``fresh``
#: (:class:`~gal_ppl.learning.fresh_mstep.FreshSGD`, the new words' lexeme steps boosted, the
#: new classifiers' damped). ``refit`` is not offered: its soft labels come from the batched
#: program, which the closed-form exact strategy alone uses, and the protocol's ``auto``
#: strategy trains through the per-lesson program, where it would refit nothing.
COUNTING_MSTEPS = ("sgd", "fresh")


def counting_msteps(name: str) -> list | None:
    """The M-steps of ``mstep=name`` (:data:`COUNTING_MSTEPS`; None for ``sgd``, the learner's own)."""
    if name not in COUNTING_MSTEPS:
        raise ValueError(f"unknown M-step {name!r}; choose one of {', '.join(COUNTING_MSTEPS)}")
    from gal_ppl.learning.mstep_choices import training_msteps  # noqa: PLC0415

    return training_msteps(name)


def supervised_relations(run: CountingRun) -> list[str]:
    """The relation classifiers fitted in ``run``'s supervised start (its attributes on a pair channel)."""
    data = run.data
    return [a for a in run.model.config["bootstrap"]["attributes"]
            if data.channels.get(data.attributes.get(a, "")) == "pair"]


def supervised_objects(run: CountingRun) -> list[str]:
    """The object classifiers fitted in ``run``'s supervised start (its attributes on an object
    channel: the colours and shapes of ``gal_ppl.experiments.relations.DEFAULT_INITIAL``)."""
    data = run.data
    return [a for a in run.model.config["bootstrap"]["attributes"]
            if data.channels.get(data.attributes.get(a, "")) != "pair"]


def replay_mstep(run: CountingRun, mode: str = "data", learning_rate: float | None = None, weight: float = 1.0,
                 relations: bool = True, objects: bool = False):
    """:class:`~gal_ppl.learning.replay_mstep.ReplaySGD` on ``run``'s supervised relations
    (:func:`supervised_relations`, with ``relations``) with the labelled pairs their supervised
    start was fitted on (:func:`gal_ppl.bootstrap.relation_training_set` of the start's
    examples, its ``l2`` and ``unsure_false``), and with ``objects`` on its supervised object
    classifiers (:func:`supervised_objects`) with the labelled objects theirs was fitted on
    (:func:`gal_ppl.bootstrap.classifier_training_set`: every object of the start's scenes,
    labelled by the truth); ``weight`` (``λ``) copies of them per pass of ``run.train + run.init``."""
    from gal_ppl.bootstrap import (  # noqa: PLC0415
        classifier_training_set,
        relation_training_set,
        supervised_examples,
    )
    from gal_ppl.learning.replay_mstep import ReplaySGD  # noqa: PLC0415

    if not (relations or objects):
        raise ValueError("replay_mstep needs relations, objects or both to replay")
    boot = run.model.config["bootstrap"]
    sup = supervised_examples(run.data, boot["attributes"], run.init)
    labelled = {r: relation_training_set(run.data, sup, r, unsure_false=bool(boot.get("unsure_false", False)))
                for r in (supervised_relations(run) if relations else [])}
    labelled.update({a: classifier_training_set(run.data, sup, a) for a in (supervised_objects(run) if objects
                                                                             else [])})
    lessons = len(run.train) + len(run.init)
    lr = {} if learning_rate is None else {"learning_rate": learning_rate}
    return ReplaySGD(labelled, share=1.0 / max(lessons, 1), l2=float(boot.get("l2", 1e-2)), mode=mode,
                     weight=weight, **lr)


def train_counting(run: CountingRun, progress: bool = False, mstep: str = "sgd",
                   learning_rate: float | None = None, anchor_relations: float | None = None,
                   anchor_bias: bool = True, replay_relations: str | None = None,
                   replay_weight: float = 1.0, replay_objects: bool = True) -> None:
    """The EM passes of :func:`run_counting` on ``run.model`` (in place); ``mstep``: the
    M-steps (:func:`counting_msteps`); ``learning_rate``: the EM step size
    (None: :class:`~gal_ppl.learning.OnlineEM`'s default); ``anchor_relations``: None (the
    default, the paper's step for every classifier) or the strength ``λ`` of
    :class:`~gal_ppl.learning.anchored_mstep.AnchoredSGD` on the supervised start's relation
    classifiers (:func:`supervised_relations`; ``inf`` keeps them fixed), an opt-in;
    ``anchor_bias=False``: anchor their weights only, the biases take the paper's step;
    ``replay_relations``: None (the default) or a mode of
    :class:`~gal_ppl.learning.replay_mstep.ReplaySGD` (``"data"``, ``"laplace"``), an opt-in:
    the supervised start's relation classifiers keep their labelled pairs in every M-step
    (semi-supervised EM; not with ``anchor_relations``); ``replay_weight``: its ``λ``, the copies
    of the labelled pairs' objective per pass (1, the default, is one); ``replay_objects`` (on by
    default since docs/experiments.md section "(87)"; ``False`` is the paper's step for them, the
    protocol before it): the supervised start's object classifiers keep their labelled objects in
    every M-step the same way (:func:`replay_mstep`'s ``objects``; in ``replay_relations``' mode,
    ``"data"`` without it)."""
    data, cfg = run.data, run.config
    msteps = counting_msteps(mstep)
    if replay_relations is None and not replay_objects and replay_weight != 1.0:
        raise ValueError("replay_weight is the weight of replay_relations' labelled pairs; name a replay mode")
    if replay_relations is not None and anchor_relations is not None:
        raise ValueError("replay_relations and anchor_relations are two M-steps of the same classifiers; "
                         "choose one")
    if replay_relations is not None or replay_objects:
        msteps = [replay_mstep(run, replay_relations or "data", learning_rate, weight=replay_weight,
                               relations=replay_relations is not None, objects=replay_objects)] + list(msteps or [])
    if anchor_relations is not None:
        from gal_ppl.learning.anchored_mstep import AnchoredSGD  # noqa: PLC0415

        lr = {} if learning_rate is None else {"learning_rate": learning_rate}
        msteps = [AnchoredSGD(supervised_relations(run), anchor_relations, anchor_bias=anchor_bias,
                                 **lr)] + list(msteps or [])
    channels = {ch: 0 for ch in sorted(set(data.channels))}
    # new relations on the relation channel only (the size block is bigger's alone)
    channels.update({ch: cfg.new_relations for ch in data.pair_channels() if ch != SIZE_CHANNEL})
    step = {} if learning_rate is None else {"learning_rate": learning_rate}
    OnlineEM(inference=run.strategy, passes=cfg.passes, seed=cfg.seed, new_classifiers=channels,
             progress=progress, msteps=msteps, **step).fit(run.model, data, list(run.train) + list(run.init))


def run_counting(path, passes: int = 3, seed: int = 0, inference: str = "auto", test_fraction: float = 0.3,
                 progress: bool = False, untrained: Sequence[str] = (), held_out_per_scene: int = 3,
                 test_per_scene: int = 0, label_sizes: bool = False, presuppose: bool = True,
                 mstep: str = "sgd", each_conjunct: bool = True,
                 replay_relations: str | None = None, unsure_false: bool = False,
                 replay_weight: float = 1.0, replay_objects: bool = True) -> dict[str, Any]:
    """The protocol of the module docstring on the dataset at ``path``; JSON-able result.
    ``presuppose``: every statement refers, so the prediction is ``argmax_{G ≠ ∅}``
    (:func:`gal_ppl.inference.presuppose.predict_nonempty`); each row also has the plain
    argmax's ``argmax_f1`` and ``argmax_exact_set``.
    ``label_sizes``: ``bigger`` joins the supervised start's labelled relations (trained from
    the pair truth of its scenes, as ``left_of`` is) instead of starting fresh: the bound on
    what learning it from pointing can give. ``mstep``: the learner's M-steps
    (:data:`COUNTING_MSTEPS`). ``each_conjunct`` (with ``presuppose``): a coordination reading
    also presupposes each of its conjuncts (:mod:`gal_ppl.grounding.conjuncts`).
    ``replay_relations``, ``replay_weight``, ``replay_objects``: :func:`train_counting`'s,
    ``unsure_false``: :func:`prepare_counting`'s (all opt-ins, off by default, but
    ``replay_objects``, on)."""
    counting_msteps(mstep)            # an unknown name fails before the featurisation
    t0 = time.perf_counter()
    run = prepare_counting(path, passes=passes, seed=seed, inference=inference, test_fraction=test_fraction,
                           progress=progress, untrained=untrained, held_out_per_scene=held_out_per_scene,
                           test_per_scene=test_per_scene, label_sizes=label_sizes, unsure_false=unsure_false)
    model, data, strategy, test = run.model, run.data, run.strategy, run.test
    rule = {"presuppose": presuppose, "each_conjunct": each_conjunct}
    language_only = evaluate_by_construction(model, data, strategy, test, **rule)
    train_counting(run, progress=progress, mstep=mstep, replay_relations=replay_relations,
                   replay_weight=replay_weight, replay_objects=replay_objects)
    joint = evaluate_by_construction(model, data, strategy, test, **rule)
    held = evaluate_by_construction(model, data, strategy, run.held_out, **rule) if run.held_out else {}
    plainish = ("plain", "relational", "negated")
    return {"data": str(path), "init": len(run.init), "train": len(run.train), "test": len(test),
            "test_extra": len(run.test_extra), "test_per_scene": test_per_scene,
            "constructions_in_training": sum(construction_of(e.logical_form) not in plainish for e in run.train),
            "untrained": sorted(set(untrained)), "fresh_relations": run.sized, "label_sizes": bool(label_sizes),
            "presuppose": bool(presuppose), "each_conjunct": bool(presuppose and each_conjunct),
            "left_out_of_training": len(run.skipped),
            "joint": joint, "language_only": language_only, "held_out_phrasing": held,
            "held_out_sentences": [[e.sentence, e.logical_form, list(e.target)] for e in run.held_out],
            "passes": passes, "mstep": mstep, "seed": seed, "replay_relations": replay_relations,
            "replay_weight": float(replay_weight), "unsure_false": bool(unsure_false),
            "replay_objects": bool(replay_objects),
            "seconds": time.perf_counter() - t0}


def summary_table(res: dict[str, Any]) -> str:
    """A markdown table: per construction, Joint and language-only F1 / exact set, and the
    counts of no reading, refused inference and empty selections (Joint); then the Joint
    scores on the held-out wordings."""
    argmax = any("argmax_exact_set" in r for r in res["joint"].values())
    lines = ["| construction | test examples | Joint F1 | Joint exact set | language-only F1 | "
             "language-only exact set | no reading | refused | empty |"
             + (" Joint F1, ∅ allowed | Joint exact set, ∅ allowed |" if argmax else ""),
             "| --- | " + "--- | " * (10 if argmax else 8)]
    order = ["plain", "relational", "negated", "count", "coordination", "superlative", "other", "between",
             "comparison", "size_superlative", "all"]
    kinds = [k for k in order if k in res["joint"]] + sorted(set(res["joint"]) - set(order))
    for k in kinds:
        j, lang = res["joint"][k], res["language_only"].get(k, {})
        lines.append(f"| {k} | {j['examples']} | {j['f1']:.2f} | {j['exact_set']:.2f} | "
                     f"{lang.get('f1', float('nan')):.2f} | {lang.get('exact_set', float('nan')):.2f} | "
                     f"{j['no_reading']} | {j['refused']} | {j['empty']} |"
                     + (f" {j['argmax_f1']:.2f} | {j['argmax_exact_set']:.2f} |" if "argmax_f1" in j else ""))
    if argmax:
        lines += ["", "Joint F1 and exact set: the prediction under the existence presupposition "
                  "(argmax over the non-empty sets); empty, and the last two columns: the plain argmax."]
    held = res.get("held_out_phrasing") or {}
    if held:
        lines += ["", "Held-out wordings (gal_ppl.synth.counting.HELD_OUT_FRAMES, HELD_OUT_COMPARISON_FRAMES), "
                  "Joint:", "",
                  "| construction | test examples | F1 | exact set | no reading | refused | empty |"
                  + (" F1, ∅ allowed | exact set, ∅ allowed |" if argmax else ""),
                  "| --- | " + "--- | " * (8 if argmax else 6)]
        for k in [k for k in order if k in held] + sorted(set(held) - set(order)):
            j = held[k]
            lines.append(f"| {k} | {j['examples']} | {j['f1']:.2f} | {j['exact_set']:.2f} | "
                         f"{j['no_reading']} | {j['refused']} | {j['empty']} |"
                         + (f" {j['argmax_f1']:.2f} | {j['argmax_exact_set']:.2f} |" if "argmax_f1" in j else ""))
    return "\n".join(lines)
