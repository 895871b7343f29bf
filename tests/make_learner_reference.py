"""Regenerate ``tests/data/learner_reference_b1.json``: the B = 1 weights of the online EM
learner as it was before minibatches (commit 6283193's update rule, one ``SVI.step`` an
example), frozen so that every later learner can be checked against it to 1e-6.

Run only on purpose (the file is the point of reference): ``.venv/bin/python
tests/make_learner_reference.py``. The run: :func:`test_learner.make_dataset` (seed 0, 24
scenes, every example), bootstrap on "yellow" and "sphere", one pass and two passes of exact
online EM, seed 0, two new colour classifiers and one shape classifier.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
OUT = HERE / "data" / "learner_reference_b1.json"


def reference_start():
    import torch
    from test_learner import make_dataset

    from gal_ppl.bootstrap import bootstrap

    torch.manual_seed(0)
    ds = make_dataset(seed=0, scenes=24)
    model = bootstrap(ds, ["yellow", "sphere"], parser_passes=5, seed=0)
    return ds, model, list(ds.examples)


def weights_of(model) -> dict:
    return {"parser": {n: float(w) for n, w in zip(model.parser.features.names,
                                                  model.parser.weights.detach().tolist())},
            "bank": {name: t.detach().reshape(-1).tolist() for name, t in model.bank.named_parameters().items()}}


def main() -> None:
    sys.path.insert(0, str(HERE))
    from gal_ppl.learning import OnlineEM

    doc = {"about": __doc__.split("\n\n")[0], "runs": {}}
    for passes in (1, 2):
        ds, model, train = reference_start()
        learner = OnlineEM(inference="exact", passes=passes, seed=0, progress=False,
                           new_classifiers={"color": 2, "shape": 1})
        learner.fit(model, ds, train)
        doc["runs"][str(passes)] = {"updates": sum(s.updates for s in learner.history_), **weights_of(model)}
    OUT.parent.mkdir(exist_ok=True)
    tmp = OUT.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc, indent=0, sort_keys=True))
    tmp.replace(OUT)
    print(f"wrote {OUT}: {[doc['runs'][k]['updates'] for k in doc['runs']]} updates")


if __name__ == "__main__":
    main()
