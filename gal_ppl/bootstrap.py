"""The supervised start of the paper (Section 5): a parser from logical forms, classifiers
from labels.

From the examples whose attributes all lie in a given set (the paper's six initial ones),
the CCG parser learns from ``(sentence, logical form)`` pairs and one classifier per
attribute learns from the objects of those examples' scenes, labelled by whether the object
has the attribute (the ``w`` labels of the supervised set).

A relation (an attribute whose type is a *pair* channel of the dataset, e.g. ``left_of`` on
``relation``) gets a relation classifier trained on the pair features of every ordered pair
of distinct objects of those scenes, labelled by the scenes' ground-truth relations; pairs
too close to call are left out.

After training, every supervised sentence is parsed again: the number whose gold logical form
is in no beam is reported (``config["bootstrap"]["unreached"]``), and bootstrap fails with a
:class:`BootstrapError` when the parser reaches none of them (it learned nothing: e.g. a
notation or a kind of form its templates cannot build).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from gal_ppl.ccg import Parser
from gal_ppl.ccg.lexicon import RELATION
from gal_ppl.data.model import Dataset, Example
from gal_ppl.errors import GalError
from gal_ppl.joint import JointModel
from gal_ppl.logic import canonical, parse_lf
from gal_ppl.perception import ClassifierBank
from gal_ppl.perception.background import keep_background
from gal_ppl.perception.recipe import RECIPE_KEY, featurisation_recipe

__all__ = [
    "BootstrapError",
    "bootstrap",
    "classifier_training_set",
    "relation_training_set",
    "supervised_examples",
    "unreached_examples",
]


class BootstrapError(GalError):
    """The supervised start learned nothing usable (e.g. no gold form reachable by the parser)."""


def is_pair_channel(data: Dataset, channel: str) -> bool:
    return data.channels.get(channel) == "pair"


def supervised_examples(data: Dataset, attributes: Sequence[str],
                        examples: Sequence[Example] | None = None) -> list[Example]:
    """Examples with a logical form whose attributes are all in ``attributes``."""
    keep = set(attributes)
    exs = data.examples if examples is None else examples
    return [e for e in exs if e.logical_form and e.attributes and set(e.attributes) <= keep]


def classifier_training_set(data: Dataset, examples: Sequence[Example], attribute: str
                            ) -> tuple[np.ndarray, np.ndarray]:
    """Features (of the attribute's channel) and 0/1 labels of the objects in the examples'
    scenes; an object is positive when its ground truth has the attribute."""
    channel = data.attributes[attribute]
    xs, ys = [], []
    for sid in sorted({e.scene for e in examples}):
        for o in data.scene(sid).objects:
            if channel in o.features:
                xs.append(np.asarray(o.features[channel], dtype=np.float32))
                ys.append(1.0 if o.has(attribute) else 0.0)
    if not xs:
        raise GalError(f"no featurised objects to train classifier {attribute!r}")
    return np.stack(xs), np.asarray(ys, dtype=np.float32)


def relation_training_set(data: Dataset, examples: Sequence[Example], relation: str,
                          unsure_false: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Pair features (of the relation's channel) and 0/1 labels of every ordered pair of
    distinct objects in the examples' scenes whose truth is known (not too close to call);
    ``unsure_false`` (an opt-in) labels the too-close-to-call pairs 0 too, the convention of the
    generator's targets (which treat them as false), so the fit sees that margin."""
    channel = data.attributes[relation]
    xs, ys = [], []
    for sid in sorted({e.scene for e in examples}):
        scene = data.scene(sid)
        pf = scene.pair_features.get(channel)
        if pf is None or relation not in scene.relations:
            continue
        ids = scene.object_ids
        for i, a in enumerate(ids):
            for j, b in enumerate(ids):
                t = None if i == j else scene.relation_truth(relation, a, b)
                if t is None and unsure_false and i != j:
                    t = False
                if t is not None:
                    xs.append(np.asarray(pf[i, j], dtype=np.float32))
                    ys.append(1.0 if t else 0.0)
    if not xs:
        raise GalError(f"no pairs with pair features and a known truth of {relation!r} to train its "
                       "relation classifier (featurise the dataset; scenes need 'relations')")
    y = np.asarray(ys, dtype=np.float32)
    if y.min() == y.max():
        raise GalError(f"relation {relation!r} is {'true' if y[0] else 'false'} for all {len(y)} labelled "
                       "pairs: nothing to learn a classifier from")
    return np.stack(xs), y


def unreached_examples(parser, examples: Sequence[Example], beam: int) -> list[Example]:
    """The examples whose gold logical form (canonical) is in no form of the parser's beam."""

    out = []
    golds: dict[str, Any] = {}   # each distinct gold form read once
    for e in examples:
        if e.logical_form not in golds:
            golds[e.logical_form] = canonical(parse_lf(e.logical_form))
        gold = golds[e.logical_form]
        forms = {canonical(z) for z in parser.parse(e.sentence, beam=beam).logical_forms}
        if gold not in forms:
            out.append(e)
    return out


def bootstrap(data: Dataset, attributes: Sequence[str], *, extractor: str = "fast",
              examples: Sequence[Example] | None = None, parser_passes: int = 10,
              beam: int = 10, seed: int = 0, l2: float = 1e-2, progress: bool = False,
              parser_kwargs: dict[str, Any] | None = None, unsure_false: bool = False) -> JointModel:
    """Train the initial :class:`JointModel` from labelled data (``data`` featurised);
    ``unsure_false``: the relations' too-close-to-call pairs labelled 0 (:func:`relation_training_set`)."""

    unknown = [a for a in attributes if a not in data.attributes]
    if unknown:
        raise GalError(f"unknown attribute(s) {unknown}; the dataset has {sorted(data.attributes)}")
    sup = supervised_examples(data, attributes, examples)
    if not sup:
        raise GalError(f"no examples with logical forms about only {list(attributes)}")
    torch.manual_seed(seed)
    parser = Parser(**(parser_kwargs or {}))
    parser.set_params(passes=parser_passes, seed=seed)
    for a in attributes:  # a relation is a binary predicate to the parser, whatever its pair channel is called
        ch = data.attributes[a]
        parser.add_constant(a, RELATION if is_pair_channel(data, ch) else ch)
    forms = {lf: parse_lf(lf) for lf in dict.fromkeys(e.logical_form for e in sup)}
    parser.fit([(e.sentence, forms[e.logical_form]) for e in sup])

    unreached = unreached_examples(parser, sup, beam)
    if len(unreached) == len(sup):
        e = unreached[0]
        raise BootstrapError(f"the parser learned nothing: the gold logical form is in no beam for all "
                             f"{len(sup)} labelled sentences (first: example {e.id!r}, {e.sentence!r} -> "
                             f"{e.logical_form}); its templates cannot build these forms or this notation")

    bank = ClassifierBank(l2=l2)
    labelled = {}
    for a in attributes:
        if is_pair_channel(data, data.attributes[a]):
            labelled[a] = relation_training_set(data, sup, a, unsure_false=unsure_false)
        else:
            labelled[a] = classifier_training_set(data, sup, a)
        bank.add(a, data.attributes[a])
    bank.fit(labelled, channel_of={a: data.attributes[a] for a in attributes})
    model = JointModel(parser=parser, bank=bank, attributes={a: data.attributes[a] for a in attributes},
                      extractor=extractor, beam=beam,
                      config={"bootstrap": {"attributes": list(attributes), "examples": len(sup),
                                            "unreached": len(unreached),
                                            "unreached_ids": [e.id for e in unreached[:20]],
                                            "parser_passes": parser_passes, "seed": seed, "l2": l2,
                                            "extractor": extractor,
                                            **({"unsure_false": True} if unsure_false else {})},
                              RECIPE_KEY: featurisation_recipe(data, extractor)})
    # the scenes it was trained on, unlabelled for any later word: a new colour's background
    keep_background(model, [data.scene(s) for s in sorted({e.scene for e in (data.examples if examples is None
                                                                             else examples)})])
    return model
