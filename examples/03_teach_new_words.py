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
# # Teaching new words: a teacher points and names what she points at
#
# The model starts from the supervised bootstrap (six known attributes: yellow, orange, purple,
# cylinder, sphere, brick). The teacher then uses words it has never seen ("these are the red
# ones", "this is a cube") while pointing at the set $G$. Each lesson is one online EM update
# (Matuszek et al. 2012, Section 4.2) on $(x, O, G)$:
#
# - new words get lexemes (`gal_ppl.learning.add_new_words`): the word paired with each fresh
#   classifier `NEW0, NEW1, ...`, with every existing lexeme's constants, and with nothing, all
#   at weight 0, so $P(z \mid x)$ is spread over their readings;
# - **E-step**: $P(z \mid x, O, G) \propto P(z \mid x)\, P(G \mid z, O)$ and
#   $P(w \mid x, O, G)$: the reading that explains the pointing best, and which objects each
#   classifier should fire on;
# - **M-step**: one gradient step, eq. (8) for the parser,
#   $E_{z \mid x,O,G}[\phi(x,z)] - E_{z \mid x}[\phi(x,z)]$ (the lexeme `red ↦ NEW0` gains weight
#   when the reading with `NEW0` explains $G$), and eq. (9) for each classifier,
#   $\sum_o (E[w_{oc} \mid x,O,G] - P(w_{oc}=1 \mid o))\, \phi(o)$ (`NEW0` learns to fire on
#   the red objects). With the exact strategy this is one step on $\log P(G \mid x,O)$.
#
# Before each lesson the page prints what the model would select; after it, what it learned.
# At the end: the learned lexeme weights of every taught word, and the accuracy of each word's
# classifier on unseen scenes. At this page's small size the teacher gives only a few lessons,
# so the shape words (and some colours) are still mixed; the full run, its command and what it
# printed are on [the experiments page](../experiments.md#the-tutorials-at-full-size).

# %% tags=["parameters"]
out = "gal-teach"  # output folder
data = None  # an existing dataset folder; None: render one into OUT/data
scenes = 8  # scenes to render without --data (the full run: 40)
rounds = 2  # times the teacher goes through the scenes (the full run: 5)
show = 4  # lessons printed in full
beam = 40  # parser beam
seed = 0  # seed of the rendering, the split, the lessons and the learner

# %% tags=["remove-cell"]
# Run as a script, the command line sets the parameters above (--help lists them).
# ruff: noqa: E402 - a notebook imports in the cell that first needs a name
import builtins

if not hasattr(builtins, "__IPYTHON__"):
    from _cli import command_line

    command_line(globals(), smoke={"scenes": 6, "rounds": 1, "show": 3})

# %%
from pathlib import Path

import torch

from gal_ppl.bootstrap import bootstrap
from gal_ppl.data.io import load_dataset
from gal_ppl.data.model import Example
from gal_ppl.experiments.splits import INITIAL, paper_split
from gal_ppl.inference import get_strategy
from gal_ppl.joint import scene_features
from gal_ppl.learning import OnlineEM
from gal_ppl.perception import featurize_dataset
from gal_ppl.synth.benchmark import ensure_benchmark

torch.set_num_threads(1)
TAUGHT = {"red": "color", "green": "color", "blue": "color", "cube": "shape", "arch": "shape",
          "triangle": "shape"}
PLURAL = {"cube": "cubes", "arch": "arches", "triangle": "triangles"}


def lesson_sentence(attribute: str, n: int) -> str:
    """What the teacher says while pointing at ``n`` objects that have ``attribute``."""
    if TAUGHT[attribute] == "color":
        return f"these are the {attribute} ones" if n > 1 else f"this is the {attribute} one"
    article = "an" if attribute[0] in "aeiou" else "a"
    return f"these are {PLURAL[attribute]}" if n > 1 else f"this is {article} {attribute}"


def lessons(data, scene_ids, rounds: int, seed: int):
    """``(scene id, sentence, G)``: per round and scene, one taught attribute present in it."""
    import numpy as np

    rng = np.random.default_rng(seed)
    out = []
    for r in range(rounds):
        for sid in [scene_ids[i] for i in rng.permutation(len(scene_ids))]:
            scene = data.scene(sid)
            present = sorted({a for o in scene.objects for a in o.attributes.values() if a in TAUGHT})
            if not present:
                continue
            a = present[rng.integers(len(present))]
            target = [o.id for o in scene.objects if o.has(a)]
            out.append((sid, lesson_sentence(a, len(target)), target))
    return out


def _example(sid, sentence, target):
    return Example(id=f"lesson-{sid}", scene=sid, sentence=sentence, target=tuple(target))


# %% [markdown]
# ## The bootstrapped model and the lesson plan

# %%
out = Path(out)
path = Path(data) if data else ensure_benchmark(out / "data", scenes, seed, progress=False, announce=print)
data = featurize_dataset(load_dataset(path))
split = paper_split(data, seed=seed)
model = bootstrap(data, INITIAL, examples=split.init, parser_passes=2, seed=seed)
print(f"bootstrapped on {len(split.init)} labelled examples; known words: {len(model.parser.known_words())}")
assert len(INITIAL) == 6   # the six known attributes
# Every word the bootstrap parser skipped ("these", "ones", ...) is new to it too and gets
# readings with NEW0.. as well; at the default beam of 10 those readings can crowd every
# complete parse out of a short sentence, so the teacher's model keeps a wider beam.
model.beam = beam
exact = get_strategy("exact")
# partial_fit(model, data, [lesson]) is one online EM update (one Pyro SVI step); words it
# has not heard get lexemes, and the first of them brings the NEW0.. classifiers
learner = OnlineEM(inference=exact, seed=seed, progress=False, new_classifiers={"color": 3, "shape": 3})
channels = sorted(set(model.bank.channels))
plan = lessons(data, split.train_scenes, rounds, seed)
print(f"{len(plan)} lessons; the first: {plan[0][1]!r} pointing at {plan[0][2]}")

# %% [markdown]
# ## The lessons
#
# One `partial_fit` per lesson: one online EM update.

# %%
taught_words: set[str] = set()
skipped = 0
for t, (sid, sentence, target) in enumerate(plan):
    scene = data.scene(sid)
    verbose = t < show or t == len(plan) - 1
    before = model.select(sentence, scene, exact)
    heard = dict(getattr(learner, "new_words_", None) or {})
    feats = scene_features(scene, channels)
    with torch.no_grad():
        prior = model.problem(sentence, scene, target=target, features=feats)
        ll = float(exact.log_likelihood(prior)) if prior is not None else float("-inf")
    learner.partial_fit(model, data, [_example(sid, sentence, target)])
    new_words = sorted(set(learner.new_words_.get("unknown_words", [])) - set(heard.get("unknown_words", [])))
    lexemes = learner.new_words_.get("lexemes_added", 0) - heard.get("lexemes_added", 0)
    taught_words |= set(new_words)
    if learner.history_[-1].updates == 0:
        skipped += 1
    if not verbose:
        continue
    print(f"\nlesson {t + 1}, scene {sid}: teacher says \u201c{sentence}\u201d and points at {target}")
    if new_words:
        print(f"  new words: {new_words} ({lexemes} lexemes added)")
    print(f"  before: the model would select {list(before.selected) if before else '(nothing)'}")
    with torch.no_grad():
        prob = model.problem(sentence, scene, target=target, features=feats)
    if prob is None:
        print("  the parser found no reading of this sentence: nothing to learn from it")
        continue
    with torch.no_grad():
        prob = prob.detach()
        post = exact.posterior(prob)
        after = exact.predict(prob)
    i = int(torch.argmax(post.z))
    print(f"  learned: log P(G|x,O) = {ll:.3f} before the step; best reading given the pointing "
          f"{prob.logical_forms[i]} ({float(post.z[i]):.2f}); now selects {list(after.selected)}")
if len(plan) > show + 1:
    print(f"\n... {len(plan)} lessons in all ({skipped} skipped: no reading could explain G)")

# %% [markdown]
# ## What the words mean now

# %%
print("\nlearned lexemes of the taught words (weight, constants); the top one is the meaning:")
weights = model.parser.lexeme_weights()
for word in [w for w in TAUGHT if w in taught_words] + [PLURAL[w] for w in PLURAL if PLURAL[w] in taught_words]:
    rows = sorted(((wt, c) for (ws, c), wt in weights.items() if ws == (word,)), reverse=True)
    print(f"  {word:<10} " + "   ".join(f"{wt:+.3f} {'/'.join(c) or '(nothing)'}" for wt, c in rows[:4]))

# %%
print("\neach word's classifier on the objects of unseen scenes (fires on / does not fire on):")
test_objs = [(o, scene_features(data.scene(s), channels), k)
             for s in split.test_scenes for k, o in enumerate(data.scene(s).objects)]
for attr in TAUGHT:
    word = attr if attr in taught_words else PLURAL.get(attr, attr)
    rows = sorted(((wt, c) for (ws, c), wt in weights.items() if ws == (word,) and len(c) == 1),
                  reverse=True)
    if not rows or not test_objs:
        continue
    const = rows[0][1][0]
    with torch.no_grad():
        fires = [(bool(model.bank.probs(f, [const])[k, 0] > 0.5), o.has(attr)) for o, f, k in test_objs]
    pos = [f for f, truth in fires if truth]
    neg = [f for f, truth in fires if not truth]
    print(f"  {word:<10} -> {const:<8} fires on {sum(pos)}/{len(pos)} {attr} objects, "
          f"stays off on {len(neg) - sum(neg)}/{len(neg)} others")

# %% [markdown]
# ## Exercises
#
# Checked at this page's size by `tests/test_exercises.py`.
#
# 1. **Teach a new word.** Give one more lesson with a word the model has never heard,
#    `learner.partial_fit(model, data, [_example(sid, "these are the zorby ones", target)])`:
#    afterwards `"zorby"` is among `model.parser.known_words()`, with one lexeme per fresh
#    classifier, and the lesson's update changed the parser's weights.
# 2. **Teach it again.** Give the same lesson a second time: the word is known now, so no
#    lexeme is added (`learner.new_words_["lexemes_added"]` does not change).
