"""Tiny hand-built features-only datasets (no images): objects with a feature vector per channel,
ordered pairs with pair features, ground-truth relations from positions on a line.

Shared by tests/test_show_info.py and tests/test_bootstrap_cli.py.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from gal_ppl.data.io import save_dataset
from gal_ppl.data.model import Dataset, Example, Scene, SceneObject

COLOURS = {"red": [1.0, 0.0, 0.0], "green": [0.0, 1.0, 0.0], "blue": [0.0, 0.0, 1.0]}
SHAPES = {"cube": [1.0, 0.0], "sphere": [0.0, 1.0]}
WORDS = {"red": "red", "green": "green", "blue": "blue", "cube": "block", "sphere": "ball"}
RELATIONS = {"left_of": "left of", "right_of": "right of"}
UNARY_FRAMES = ["the {} ones", "these are {}", "the {} things", "look at the {} ones"]


def _scene(sid: str, k: int, rng: np.random.Generator, long_names: bool) -> Scene:
    objs, xs = [], []
    cols, shps = list(COLOURS), list(SHAPES)
    for i in range(4):
        c = cols[(k + i) % 3]
        s = shps[(k + 2 * i + i // 2) % 2]
        oid = f"o{i}"
        attrs = {"color": c, "shape": s}
        if long_names:
            attrs["material_and_surface_finish"] = ["a_very_long_attribute_name_indeed", "glossy"]
        feats = {"color": np.asarray(COLOURS[c]) + rng.normal(0, 0.1, 3),
                 "shape": np.asarray(SHAPES[s]) + rng.normal(0, 0.1, 2)}
        objs.append(SceneObject(id=oid, attributes=attrs, features=feats))
        xs.append(float(i) + rng.normal(0, 0.05))
    ids = [o.id for o in objs]
    pf = np.zeros((4, 4, 2))
    left, right = set(), set()
    for a in range(4):
        for b in range(4):
            if a != b:
                d = xs[b] - xs[a]
                pf[a, b] = [d, abs(d)]
                (left if d > 0 else right).add((ids[a], ids[b]))
    return Scene(id=sid, objects=objs, pair_features={"relation": pf},
                 relations={"left_of": frozenset(left), "right_of": frozenset(right)},
                 relations_unsure={"left_of": frozenset(), "right_of": frozenset()})


def _examples(scene: Scene, rng: np.random.Generator, relational: bool) -> list[Example]:
    from gal_ppl.logic import evaluate, parse_lf

    out = []
    ids = scene.object_ids
    truth = {(a, o.id): o.has(a) for o in scene.objects for a in [*COLOURS, *SHAPES]}
    for r in RELATIONS:
        truth.update({(r, a, b): (a, b) in scene.relations[r] for a in ids for b in ids})
    for attr in [*COLOURS, *SHAPES]:
        ch = "color" if attr in COLOURS else "shape"
        lf = f"λx.{ch}(x,{attr})"
        g = evaluate(parse_lf(lf), ids, truth)
        if g:
            frame = UNARY_FRAMES[int(rng.integers(len(UNARY_FRAMES)))]
            out.append(Example(id=f"{scene.id}-{attr}", scene=scene.id, sentence=frame.format(WORDS[attr]),
                               target=tuple(sorted(g)), logical_form=lf, attributes=(attr,),
                               words={WORDS[attr]: attr}))
    if relational:
        for r, phrase in RELATIONS.items():
            for a in SHAPES:
                for b in COLOURS:
                    lf = f"λx.shape(x,{a}) ∧ ∃y.{r}(x,y) ∧ color(y,{b})"
                    g = evaluate(parse_lf(lf), ids, truth)
                    fits = {o.id for o in scene.objects if o.has(a)}
                    if not g or fits <= g:  # the relation must matter
                        continue
                    out.append(Example(id=f"{scene.id}-{a}-{r}-{b}", scene=scene.id,
                                       sentence=f"the {WORDS[a]} {phrase} the {WORDS[b]} one",
                                       target=tuple(sorted(g)), logical_form=lf, attributes=(a, r, b),
                                       words={WORDS[a]: a, phrase: r, WORDS[b]: b}))
    return out


def make_features_dataset(root: Path | None = None, scenes: int = 6, seed: int = 0, relational: bool = True,
                          long_names: bool = False, pair_channel: str = "relation") -> Dataset:
    """A features-only dataset of ``scenes`` scenes with four objects each; saved to ``root``
    (a dataset folder) when given. ``long_names`` adds an attribute channel and values of 30+
    characters (a channel of ground truth only: no features, no classifier); ``pair_channel``
    names the pair channel (any name a data set may declare)."""
    rng = np.random.default_rng(seed)
    sc = {f"s{k}": _scene(f"s{k}", k, rng, long_names) for k in range(scenes)}
    exs = [e for s in sc.values() for e in _examples(s, rng, relational)]
    attrs = {**{c: "color" for c in COLOURS}, **{s: "shape" for s in SHAPES}}
    channels = {"color": "object", "shape": "object"}
    if relational:
        attrs.update({r: pair_channel for r in RELATIONS})
        channels[pair_channel] = "pair"
        for s in sc.values():   # the data set's own name for its pair channel
            s.pair_features = {pair_channel: s.pair_features["relation"]}
    if long_names:
        attrs.update({"a_very_long_attribute_name_indeed": "material_and_surface_finish",
                      "glossy": "material_and_surface_finish"})
        channels["material_and_surface_finish"] = "object"
    ds = Dataset(scenes=sc, examples=exs, attributes=attrs, seed=seed, name="tiny-features",
                 channels=channels)
    if not relational:
        for s in sc.values():
            s.pair_features, s.relations, s.relations_unsure = {}, {}, {}
    if root is not None:
        save_dataset(ds, root)
    return ds
