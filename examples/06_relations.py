# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Relations: "the cube left of the red ball", learned from labels, then from pointing
#
# The model of Matuszek et al. (2012) gains binary atoms. A relational logical form such as
# `λx.shape(x,cube) ∧ ∃y.left_of(x,y) ∧ color(y,red) ∧ shape(y,sphere)` reads, beside the
# attribute classifiers $P(w_{oc} = 1 \mid o)$, relation classifiers on every ordered pair of
# objects, $P(r(o_1,o_2) = 1 \mid O) = \sigma(\theta_r \cdot \psi(o_1,o_2))$, where $\psi$ are
# *pair features* computed from the two segments' geometry in the table's frame (offsets along
# the table's left-right and depth axes as the camera sees them, height difference, distance,
# footprint gap and overlap, relative size; `gal_ppl.perception.relations`). The story becomes
#
# $$P(G \mid x, O) = \sum_z \sum_w \sum_r P(z \mid x)\, P(w \mid O)\, P(r \mid O)\, P(G \mid z, w, r).$$
#
# This page renders the `toys-relations` benchmark (ground-truth relations from the geometry
# with a margin, relational and negated descriptions), bootstraps the parser and the
# classifiers (attributes and `left_of`, `right_of`, `in_front_of`) from labelled logical
# forms, checks each relation classifier against the geometric truth of unseen scenes, runs
# online EM from pointing (semi-supervised: the labelled sentences stay in as pointing, while
# `behind` and `near`, new words, get new relation classifiers), and selects objects for a
# relational sentence of an unseen scene, drawing the pair relations the selection relied on.
# The page's size is small; `gal experiment relations` runs the full protocol
# ([experiments](../experiments.md)).

# %% tags=["parameters"]
out = "gal-relations"  # output folder
data = None  # a dataset with relations; None: render toys-relations into OUT/data
scenes = 5  # scenes to render without --data (the full run: 60)
passes = 1  # online EM passes (the full run: 3)
inference = "auto"  # inference strategy
seed = 0  # seed of the rendering, the bootstrap and the learner

# %% tags=["remove-cell"]
# Run as a script, the command line sets the parameters above (--help lists them).
# ruff: noqa: E402 - a notebook imports in the cell that first needs a name
import builtins

if not hasattr(builtins, "__IPYTHON__"):
    from _cli import command_line

    command_line(globals(), smoke={"scenes": 5, "passes": 1})

# %%
from pathlib import Path

import torch

from gal_ppl.bootstrap import bootstrap, relation_training_set
from gal_ppl.data.io import load_dataset
from gal_ppl.data.rgbd import load_frame
from gal_ppl.errors import GalError
from gal_ppl.experiments.relations import DEFAULT_INITIAL, RelationsBlocked, check_support, relation_split
from gal_ppl.inference import get_strategy
from gal_ppl.learning import OnlineEM
from gal_ppl.perception import featurize_dataset, featurize_scene
from gal_ppl.perception.relations import RELATIONS
from gal_ppl.synth.benchmark import ensure_benchmark
from gal_ppl.viz import draw_objects, draw_relations, relied_pairs, save_png, show_picture

torch.set_num_threads(1)


# %% [markdown]
# ## The relational benchmark and its split

# %%
out = Path(out)
out.mkdir(parents=True, exist_ok=True)
path = data or ensure_benchmark(out / "data", scenes, seed, progress=False, announce=print,
                                benchmark="toys-relations")
data = featurize_dataset(load_dataset(path))
scene_ids = sorted(data.scenes)
test_scenes = set(scene_ids[: max(1, len(scene_ids) // 4)])
init, train, test = relation_split(data, DEFAULT_INITIAL, test_scenes)
print(f"{len(data.examples)} examples over {len(scene_ids)} scenes: {len(init)} labelled, {len(train)} "
      f"pointing only, {len(test)} on {len(test_scenes)} unseen scenes")
for e in data.examples[:4]:
    print(f"  {e.sentence!r:55} -> {e.logical_form}  G={list(e.target)}")

# %% [markdown]
# ## Bootstrap: relation classifiers from labels

# %%
model = bootstrap(data, list(DEFAULT_INITIAL), examples=init, parser_passes=2, seed=seed)
boot = model.config["bootstrap"]
print(f"bootstrap: gold form reached for {boot['examples'] - boot['unreached']} of {boot['examples']} "
      "labelled sentences")
print("relation classifiers against the geometric truth of the unseen scenes' pairs:")
for r in RELATIONS:
    if r not in model.bank:
        continue
    x, y = relation_training_set(data, test, r)
    with torch.no_grad():
        p = model.bank.probs({"relation": x}, [r])[:, 0].numpy()
    print(f"  {r:12} {((p > 0.5) == (y > 0.5)).mean():.0%} of {len(y)} pairs")

# %% [markdown]
# ## Online EM from pointing

# %%
strategy = get_strategy(inference)
try:
    print("support:", check_support(model, data, init, strategy))
    blocked = False
except RelationsBlocked as err:
    print(f"stopping before online EM: {err}")
    blocked = True
if not blocked:
    # the labelled examples stay in the passes as pointing (sentence and G): semi-supervised EM
    OnlineEM(inference=strategy, passes=passes, seed=seed, progress=False,
             new_classifiers={"relation": 2}).fit(model, data, list(train) + list(init))

# %% [markdown]
# ## A relational sentence of an unseen scene
#
# The selection, and the pair relations (the model's own atoms, as its classifiers decide them)
# that the most probable reading relied on.

# %%
rel_test = [e for e in test if any(data.attributes.get(a) == "relation" for a in e.attributes)] or test
e = rel_test[0]
scene = data.scene(e.scene)
pred = None
if not blocked:
    try:
        pred = model.select(e.sentence, scene, strategy)
    except GalError as err:
        print(f"selection failed: {err}")
selected = list(pred.selected) if pred else []
print(f"{e.sentence!r}: selected {selected}, pointed at {list(e.target)}")
raw = load_dataset(path).scene(e.scene)
frame = load_frame(raw)
masks = {o.id: o.mask for o in featurize_scene(raw).objects}  # segments as featurise made them
prob = model.problem(e.sentence, scene)
pairs = []
if prob is not None:
    prob = prob.detach()
    ids = scene.object_ids
    truth = {(c, o): bool(prob.logits[i, k] > 0) for k, c in enumerate(prob.classifiers) for i, o in enumerate(ids)}
    for j, r in enumerate(prob.relations):
        truth.update({(r, a, b): bool(prob.relation_logits[i1, i2, j] > 0) and a != b
                      for i1, a in enumerate(ids) for i2, b in enumerate(ids)})
    z = prob.logical_forms[int(torch.argmax(prob.log_prior))]
    try:
        pairs = relied_pairs(z, ids, selected, truth)
    except GalError:
        pairs = []
pic = draw_objects(frame["rgb"], masks, highlight=selected, title=f"{e.sentence}  ->  {selected}")
pic = draw_relations(pic, masks, pairs, top=pic.shape[0] - frame["rgb"].shape[0])
save_png(out / "relations.png", pic)
print(f"{len(pairs)} pair relations drawn")
show_picture(out / "relations.png")

# %% [markdown]
# ## Exercises
#
# Checked at this page's size by `tests/test_exercises.py`.
#
# 1. **Swap the strategy.** Compute a relational sentence's $\log P(G \mid x, O)$ with
#    `get_strategy("exact")` and with `get_strategy("enum:story=relational")` (the relational
#    Pyro story, every atom a site): the two agree to 1e-6 where the story can enumerate the
#    problem; beyond its limit of shared atoms (`max_shared`) it refuses with an
#    `UnsupportedProblem` that names the form.
# 2. **Read a relation classifier.** `model.bank.probs({"relation": x}, ["left_of"])` on the
#    pair features `x, y = relation_training_set(data, test, "left_of")`: after the bootstrap
#    it agrees with the geometric truth on more than half of the unseen pairs.
