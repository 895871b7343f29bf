"""The supervised start of the paper (Section 5): a parser from logical forms, classifiers
from labels.

From the examples whose attributes all lie in a given set (the paper's six initial ones),
the CCG parser learns from ``(sentence, logical form)`` pairs and one classifier per
attribute learns from the objects of those examples' scenes, labelled by whether the object
has the attribute (the ``w`` labels of the supervised set).
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np
import torch

from gal_ppl.data.model import Dataset, Example
from gal_ppl.errors import GalError
from gal_ppl.joint import JointModel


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


def bootstrap(data: Dataset, attributes: Sequence[str], *, extractor: str = "fast",
              examples: Sequence[Example] | None = None, parser_passes: int = 10,
              beam: int = 10, seed: int = 0, l2: float = 1e-2, progress: bool = False,
              parser_kwargs: dict[str, Any] | None = None) -> JointModel:
    """Train the initial :class:`JointModel` from labelled data (``data`` featurised)."""
    from gal_ppl.ccg import Parser
    from gal_ppl.logic import parse_lf
    from gal_ppl.perception import ClassifierBank

    unknown = [a for a in attributes if a not in data.attributes]
    if unknown:
        raise GalError(f"unknown attribute(s) {unknown}; the dataset has {sorted(data.attributes)}")
    sup = supervised_examples(data, attributes, examples)
    if not sup:
        raise GalError(f"no examples with logical forms about only {list(attributes)}")
    torch.manual_seed(seed)
    parser = Parser(**(parser_kwargs or {}))
    for a in attributes:
        parser.add_constant(a, data.attributes[a])
    parser.fit([(e.sentence, parse_lf(e.logical_form)) for e in sup], passes=parser_passes, seed=seed)

    bank = ClassifierBank()
    labelled = {}
    for a in attributes:
        labelled[a] = classifier_training_set(data, sup, a)
        bank.add(a, data.attributes[a])
    bank.fit(labelled, channel_of={a: data.attributes[a] for a in attributes}, l2=l2, seed=seed)
    return JointModel(parser=parser, bank=bank, attributes={a: data.attributes[a] for a in attributes},
                      extractor=extractor, beam=beam,
                      config={"bootstrap": {"attributes": list(attributes), "examples": len(sup),
                                            "parser_passes": parser_passes, "seed": seed, "l2": l2,
                                            "extractor": extractor}})
