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
# # Editing the generative story: a teacher who sometimes misses an object
#
# The paper's story (eq. 1) makes pointing deterministic:
#
# $$P(G \mid x, O) = \sum_z \sum_w P(z \mid x)\, P(w \mid O)\, P(G \mid z, w), \qquad
#   P(G \mid z, w) = [G = z(w)]$$
#
# so a teacher who forgets to point at one red object forces the model to believe that object
# is *not* red (or that the sentence meant something else): $P(G \mid x, O)$ of that example
# can be tiny, and its gradient (eqs. 8-9) large and wrong. A noisy-pointing story replaces the
# hard agreement by a per-object noise term:
#
# $$P(G \mid z, w) = \prod_o (1 - \varepsilon)^{[o \in G] = [o \in z(w)]}\,
#   \varepsilon^{[o \in G] \neq [o \in z(w)]}$$
#
# In `gal_ppl.models` the observation model is one method, `Story.agreement(selected, target)`
# ($\log P(G_o \mid o \in z(w))$, broadcast over the enumerated sites), so the edit is three
# lines on the Pyro program `JointStory` ($z$ and every $w_{oc}$ enumerated) or `CollapsedStory`
# ($w$ summed out, same $P(G \mid x,O)$, faster). `EnumStrategy(story)` runs any story with
# `TraceEnum_ELBO`. Training is Pyro's SVI loop (`OnlineEM`); the guide (`EMGuide(E-step)`) is
# the posterior of the chosen strategy, so training with the edited story is swapping the
# guide's E-step, one line.
#
# The page corrupts the training pointing (with probability `miss` the teacher drops one object
# of a $G$ with two or more), trains one model with the paper's story and one with the noisy
# story from the same bootstrap, and evaluates both on clean test scenes with the paper's
# (exact) predictor. At this small size the two test scores say little; the full run, its
# command and what it printed are on [the experiments page](../experiments.md#the-tutorials-at-full-size).

# %% tags=["parameters"]
out = "gal-noisy"  # output folder
data = None  # an existing dataset folder; None: render one into OUT/data
scenes = 6  # scenes to render without --data (the full run: 40)
passes = 1  # online EM passes (the full run: 5)
miss = 1.0  # chance the teacher misses an object of a G with two or more (the full run: 0.3)
eps = 0.05  # pointing noise of the edited story
story = "collapsed"  # which Pyro story to edit: collapsed, or joint (every w explicit, slower)
max_train = 8  # training examples used, the corrupted ones first (0: all; the full run: 0)
seed = 0  # seed of the rendering, the split, the corruption and the learner

# %% tags=["remove-cell"]
# Run as a script, the command line sets the parameters above (--help lists them).
# ruff: noqa: E402 - a notebook imports in the cell that first needs a name
import builtins

if not hasattr(builtins, "__IPYTHON__"):
    from _cli import command_line

    command_line(globals(), smoke={"scenes": 6, "passes": 1, "miss": 1.0, "max_train": 8})

# %%
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from gal_ppl.bootstrap import bootstrap
from gal_ppl.data.io import load_dataset
from gal_ppl.evaluation import evaluate_model
from gal_ppl.experiments.splits import INITIAL, paper_split
from gal_ppl.inference import get_strategy
from gal_ppl.inference.enum import EnumStrategy
from gal_ppl.joint import JointModel
from gal_ppl.learning import EMGuide, OnlineEM
from gal_ppl.models import CollapsedStory, JointStory
from gal_ppl.perception import featurize_dataset
from gal_ppl.synth.benchmark import ensure_benchmark

torch.set_num_threads(1)

# %% [markdown]
# ## The edit: three lines of `agreement`

# %%
class NoisyPointing(JointStory):
    """The joint story with pointing noise: each object's membership in ``G`` is flipped with
    probability ``eps`` (``log P(G_o | o ∈ z(w))`` is ``log(1-eps)`` or ``log eps``)."""

    name = "noisy-joint"

    def __init__(self, eps: float = 0.05):
        self.eps = eps

    def agreement(self, selected, target):
        eps = torch.tensor(self.eps, dtype=torch.float64)
        return torch.where(selected == target, torch.log1p(-eps), torch.log(eps))


class NoisyPointingCollapsed(CollapsedStory):
    """The same observation model on the collapsed story (``w`` summed out analytically)."""

    name = "noisy-collapsed"
    __init__ = NoisyPointing.__init__
    agreement = NoisyPointing.agreement


# %% [markdown]
# ## A teacher who misses objects

# %%
def miss_one(examples, p: float, seed: int):
    """Examples where, with probability ``p``, one object of a ``G`` of two or more is dropped."""
    rng = np.random.default_rng([seed, 5])
    res, n = [], 0
    for e in examples:
        if len(e.target) >= 2 and rng.random() < p:
            drop = int(rng.integers(len(e.target)))
            e = replace(e, target=tuple(t for i, t in enumerate(e.target) if i != drop))
            n += 1
        res.append(e)
    return res, n


out = Path(out)
path = Path(data) if data else ensure_benchmark(out / "data", scenes, seed, progress=False, announce=print)
dataset = featurize_dataset(load_dataset(path))
split = paper_split(dataset, seed=seed)
train, n_missed = miss_one(split.train, miss, seed)
if max_train:   # a few examples, the corrupted ones first
    changed = [e.target != o.target for e, o in zip(train, split.train)]
    train = ([e for e, c in zip(train, changed) if c] + [e for e, c in zip(train, changed) if not c])[:max_train]
print(f"{len(train)} training examples, the teacher missed one object in {n_missed}")
init = bootstrap(dataset, INITIAL, examples=split.init, parser_passes=2, seed=seed)

# %% [markdown]
# ## One missed object under both stories
#
# The same problem: the missed object makes it less likely under the paper's story than under
# the edited one (checked here).

# %%
deterministic = {"collapsed": CollapsedStory, "joint": JointStory}[story]()
noisy = {"collapsed": NoisyPointingCollapsed, "joint": NoisyPointing}[story](eps)
stories = {"paper (deterministic pointing)": deterministic, f"edited (pointing noise eps={eps})": noisy}
original = {e.id: e for e in split.train + split.init}
# the first corrupted training example that the bootstrapped parser can pose; if it knows none
# of their words yet (new words are learned in training), a labelled example with one object
# dropped the same way
labelled_missed, _ = miss_one(split.init, 1.0, seed)
candidates = [e for e in train + labelled_missed if e.target != original[e.id].target]
missed = prob = None
for e in candidates:
    prob = init.problem(e.sentence, dataset.scene(e.scene), target=e.target)
    if prob is not None:
        missed = e
        break
if missed is None:
    print("no corrupted example that the bootstrapped parser can pose: raise miss or max_train")
else:
    print(f"a missed object: \u201c{missed.sentence}\u201d, pointed at {list(missed.target)} "
          f"(the sentence's objects: {list(original[missed.id].target)})")
    with torch.no_grad():
        lls = {label: float(EnumStrategy(st).log_likelihood(prob.detach())) for label, st in stories.items()}
    for label, ll in lls.items():
        print(f"  log P(G|x,O) under the {label} story: {ll:.3f}")
    paper_ll, edited_ll = lls.values()
    assert paper_ll < edited_ll, "the text above says the paper's story finds the missed object less likely"

# %% [markdown]
# ## Training with each story
#
# The story enters through the guide's E-step: `EMGuide(EnumStrategy(story))`.

# %%
test = dataset.subset(examples=split.test)
with tempfile.TemporaryDirectory() as tmp:
    init.save(Path(tmp) / "init")     # both learners start from the same model
    for label, st in stories.items():
        model = JointModel.load(Path(tmp) / "init")
        learner = OnlineEM(inference=EMGuide(EnumStrategy(st)), passes=passes, seed=seed, progress=False)
        learner.fit(model, dataset, train)
        h = learner.history_[-1]
        scores, _ = evaluate_model(model, test, get_strategy("exact"), split.test)
        print(f"{label}: last pass {h.updates} updates, {h.skipped_inconsistent} impossible, "
              f"{sum(s.seconds for s in learner.history_):.1f} s; clean test F1 {scores.f1:.2f} "
              f"(P {scores.precision:.2f}, R {scores.recall:.2f})")

# %% [markdown]
# ## Exercises
#
# Checked at this page's size by `tests/test_exercises.py`.
#
# 1. **Pointing at random.** Set `eps = 0.5`: every $G$ is then equally likely whatever $z$
#    and $w$ are, so $\log P(G \mid x, O) = |O| \log 0.5$ for every example (the story no
#    longer listens to the sentence).
# 2. **Swap the story.** Set `story = "joint"`: the joint story enumerates every $w_{oc}$
#    instead of summing it out, and gives the same $\log P(G \mid x, O)$ as the collapsed one
#    (to 1e-6), more slowly.
