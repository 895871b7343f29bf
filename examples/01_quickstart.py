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
# # Quickstart: from a rendered benchmark to a model that selects objects
#
# The joint model of Matuszek et al. (ICML 2012) explains a pointed-at set of objects $G$
# given a sentence $x$ and the segmented objects $O$ of a scene (eq. 1):
#
# $$P(G \mid x, O) = \sum_z \sum_w P(z \mid x)\, P(w \mid O)\, P(G \mid z, w)$$
#
# - $P(z \mid x)$: a probabilistic CCG parser's beam of logical forms, e.g.
#   `λx.color(x,red) ∧ shape(x,cube)`;
# - $P(w \mid O) = \prod_{o,c} \sigma(\theta_c \cdot \phi(o))^{w_{oc}}
#   (1 - \sigma(\theta_c \cdot \phi(o)))^{1 - w_{oc}}$: one logistic classifier per attribute
#   over the object's features;
# - $P(G \mid z, w)$: all mass on $G = z(w)$, the objects that $z$ selects when the
#   classifiers output $w$.
#
# This tutorial walks the whole loop: render a small synthetic RGB-D benchmark, segment and
# featurise it, split it as the paper does (six attributes known at the start, six to learn
# from pointing), **bootstrap** (Section 5), **online EM** (Section 4.2, eqs. 8-9) and
# **object selection** $\arg\max_G P(G \mid x, O)$ on an unseen scene.
#
# The parameters cell below is the size this page was executed at: small, so that the site
# builds in minutes. The numbers it prints are those of this small size; the full
# run (`--scenes 40 --passes 10`), its command and what it printed are on
# [the experiments page](../experiments.md#the-tutorials-at-full-size).

# %% tags=["parameters"]
out = "gal-quickstart"  # output folder
data = None  # an existing dataset folder; None: render one into OUT/data
scenes = 12  # scenes to render (the full run: 40)
passes = 3  # online EM passes (the full run: 10, as the paper)
seed = 0  # seed of the rendering, the split and the learner

# %% tags=["remove-cell"]
# Run as a script, the command line sets the parameters above (--help lists them).
# ruff: noqa: E402 - a notebook imports in the cell that first needs a name
import builtins

if not hasattr(builtins, "__IPYTHON__"):
    from _cli import command_line

    command_line(globals(), smoke={"scenes": 6, "passes": 1})

# %%
import time
from pathlib import Path

import numpy as np
import torch

from gal_ppl.bootstrap import bootstrap
from gal_ppl.data.io import load_dataset
from gal_ppl.evaluation import evaluate_model
from gal_ppl.experiments.splits import INITIAL, paper_split
from gal_ppl.inference import get_strategy
from gal_ppl.learning import OnlineEM
from gal_ppl.perception import featurize_dataset, featurize_scene
from gal_ppl.synth.benchmark import ensure_benchmark
from gal_ppl.viz import draw_objects, save_png, show_picture

torch.set_num_threads(1)
out = Path(out)
out.mkdir(parents=True, exist_ok=True)
t0 = time.perf_counter()


# %% [markdown]
# ## 1. Render and featurise
#
# `ensure_benchmark` renders the `toys` benchmark (RGB-D frames of objects on a table, each
# with sentences and the set $G$ the teacher pointed at); `featurize_dataset` finds the table
# plane, segments the objects above it and computes each segment's colour and shape features
# $\phi(o)$ (cached in the dataset folder).

# %%
path = Path(data) if data else ensure_benchmark(out / "data", scenes, seed, progress=False, announce=print)
raw = load_dataset(path)
dataset = featurize_dataset(raw, extractor="fast")
split = paper_split(dataset, seed=seed)
print(f"{len(dataset.scenes)} scenes, {len(dataset.examples)} examples; split {split.summary()}")
print("known from the start (labelled):", ", ".join(INITIAL))
assert len(INITIAL) == 6   # the six known attributes; the other six are learned from pointing

# %% [markdown]
# One scene with one of its sentences; the objects the teacher pointed at are outlined in green.

# %%
example = dataset.examples[0]
scene_pixels = featurize_scene(raw.scene(example.scene), "fast")
masks = {o.id: o.mask for o in scene_pixels.objects}
save_png(out / "scene.png", draw_objects(scene_pixels.info["_rgb"], masks, highlight=set(example.target),
                                         title=f"\u201c{example.sentence}\u201d  G = {set(example.target)}"))
show_picture(out / "scene.png")

# %% [markdown]
# ## 2. Bootstrap
#
# The supervised start: the parser learns from (sentence, logical form) pairs of the initial
# examples, and one logistic classifier per known attribute from labelled objects. The new
# words (red, green, blue, cube, arch, triangle) are still unknown, so test F1 is low.

# %%
model = bootstrap(dataset, INITIAL, examples=split.init, parser_passes=2, seed=seed)
test = dataset.subset(examples=split.test)
exact = get_strategy("exact")
before, _ = evaluate_model(model, test, exact, split.test)
print(f"bootstrapped: test F1 {before.f1:.2f} (P {before.precision:.2f}, R {before.recall:.2f})")

# %% [markdown]
# The parser's beam for a sentence of the labelled examples, and its best derivation (as in
# Figure 2 of the paper):

# %%
result = model.parser.parse(split.init[0].sentence)
print(f"\u201c{split.init[0].sentence}\u201d (labelled {split.init[0].logical_form})")
for z, p in list(zip(result.logical_forms, result.probs()))[:3]:
    print(f"{p:.3f}  {z}")
if len(result):
    print()
    print(result.derivation(0).draw())

# %% [markdown]
# ## 3. Online EM from pointing
#
# Per training example $(x, O, G)$ the E-step computes $P(z, w \mid x, O, G)$ and the M-step
# steps the parser weights along eq. (8),
# $E_{z \mid x,O,G}[\phi(x,z)] - E_{z \mid x}[\phi(x,z)]$, and each classifier along eq. (9),
# $\sum_o (E[w_{oc} \mid x,O,G] - P(w_{oc} = 1 \mid o))\, \phi(o)$. Unknown words get
# lexemes pairing them with fresh classifiers `NEW0, NEW1, ...`.

# %%
def report(k, _model, stats):
    print(f"  pass {k + 1}: {stats.updates} updates, mean log P(G|x,O) {stats.mean_log_likelihood:.3f}, "
          f"{stats.skipped_inconsistent} impossible, {stats.skipped_empty} unparsed, {stats.seconds:.1f} s")


learner = OnlineEM(inference="exact", passes=passes, seed=seed, progress=False, callback=report)
learner.fit(model, dataset, split.train)
words = learner.new_words_["unknown_words"]
print(f"new words: {', '.join(words[:20])}{' ...' if len(words) > 20 else ''}")
after, _ = evaluate_model(model, test, exact, split.test)
print(f"trained (online EM from pointing only): test F1 {after.f1:.2f} "
      f"(P {after.precision:.2f}, R {after.recall:.2f})")
model.save(out / "model")
print(f"model written to {out / 'model'} (usable with gal predict)")

# %% [markdown]
# ## 4. Object selection on an unseen scene
#
# $\arg\max_G P(G \mid x, O)$ for the test examples' own sentences; selected objects are
# outlined in green, and the title says what the teacher pointed at.

# %%
sid = max(split.test_scenes, key=lambda s: sum(e.scene == s for e in split.test))
sentences = [(e.sentence, list(e.target)) for e in split.test if e.scene == sid][:3] or [("the red ones", [])]
scene = featurize_scene(raw.scene(sid), model.extractor)   # with pixel masks and the RGB image
masks = {o.id: o.mask for o in scene.objects}
panels = []
for sentence, truth in sentences:
    pred = model.select(sentence, scene, exact)
    chosen = [] if pred is None else list(pred.selected)
    print(f"  {sid}: \u201c{sentence}\u201d -> selected {chosen or '(nothing)'}, pointed at {truth}")
    panels.append(draw_objects(scene.info["_rgb"], masks, highlight=set(chosen),
                               title=f"\u201c{sentence}\u201d  selected {{{', '.join(chosen)}}}  "
                                     f"pointed at {{{', '.join(truth)}}}"))
width = max(p.shape[1] for p in panels)
panels = [np.pad(p, ((0, 4), (0, width - p.shape[1]), (0, 0))) for p in panels]
save_png(out / "selections.png", np.concatenate(panels, axis=0))
show_picture(out / "selections.png")
print(f"({time.perf_counter() - t0:.0f} s in all)")

# %% [markdown]
# ## Exercises
#
# Each has an expected outcome, checked by `tests/test_exercises.py` (on a 6-scene benchmark,
# the smallest of the tutorials' sizes).
#
# 1. **Change the beam.** Set `model.beam = 1` and pose a problem with a labelled sentence,
#    `model.problem(split.init[0].sentence, scene)`: the beam holds one logical form, so
#    $P(z \mid x) = 1$ for it (`problem.log_prior` is `[0.]`).
# 2. **Swap the strategy.** Train from the same bootstrap with `OnlineEM(inference="enum")`
#    instead of `"exact"`: `enum` runs the Pyro story under `TraceEnum_ELBO`, `exact` the closed
#    form, and both are exact, so the two trained models' parser weights agree to 1e-6 and they
#    select the same objects on every test example.
# 3. **Add a synonym.** `model.parser.add_lexeme(("golden",), ("yellow",), weight=w)` with `w`
#    the largest weight of a lexeme that means yellow (`max(v for (words, consts), v in
#    model.parser.lexeme_weights().items() if consts == ("yellow",))`): the parser's best
#    reading of "the golden one" then names yellow (`color(x,yellow)`), a word it never saw.
