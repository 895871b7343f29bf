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
# # The generative story and online EM, equation by equation
#
# This page takes one grounding problem (a sentence $x$, a scene's objects $O$, the pointed-at
# set $G$) and computes each quantity of Matuszek et al. (ICML 2012) twice: by hand, by brute
# force over every latent value, and with the library. Each equation sits next to the code
# that computes it, and a cell checks that the two agree.
#
# **The story** (Section 4.1). Given $x$ and $O$:
#
# 1. the parser draws a logical form from its beam,
#    $z \sim P(z \mid x) = \exp(\beta \cdot \phi(x, z)) / \sum_{z'} \exp(\beta \cdot \phi(x, z'))$;
# 2. every classifier $c$ fires on every object $o$ independently,
#    $w_{oc} \sim \mathrm{Bernoulli}(\sigma(\theta_c \cdot \phi(o)))$;
# 3. the teacher points at $G = z(w)$, the objects that $z$ selects when the classifiers say $w$.
#
# So (eq. 1)
#
# $$P(G \mid x, O) = \sum_z \sum_w P(z \mid x)\, P(w \mid O)\, [G = z(w)].$$

# %% tags=["parameters"]
out = "gal-story"  # output folder
data = None  # an existing dataset folder; None: render one into OUT/data
scenes = 6  # scenes to render without --data
max_cells = 14  # the largest |O|·K a problem may have (brute force sums 2^(|O|·K) values of w)
seed = 0  # seed of the rendering and the bootstrap

# %% tags=["remove-cell"]
# Run as a script, the command line sets the parameters above (--help lists them).
# ruff: noqa: E402 - a notebook imports in the cell that first needs a name
import builtins

if not hasattr(builtins, "__IPYTHON__"):
    from _cli import command_line

    command_line(globals(), smoke={"scenes": 6})

# %%
import inspect
import itertools
import math
from dataclasses import replace
from pathlib import Path

import torch

from gal_ppl.bootstrap import bootstrap
from gal_ppl.data.io import load_dataset
from gal_ppl.experiments.splits import INITIAL, paper_split
from gal_ppl.inference import get_strategy
from gal_ppl.learning import OnlineEM
from gal_ppl.logic import evaluate
from gal_ppl.models import JointStory
from gal_ppl.perception import featurize_dataset
from gal_ppl.synth.benchmark import ensure_benchmark
from gal_ppl.viz import showcase_problem

torch.set_num_threads(1)
torch.set_default_dtype(torch.float64)

# %% [markdown]
# ## One problem
#
# A model bootstrapped on the labelled examples (six attributes known), and the example with the
# largest beam whose $|O| \cdot K$ is small enough to enumerate $w$.

# %%
path = Path(data) if data else ensure_benchmark(Path(out) / "data", scenes, seed, progress=False)
dataset = featurize_dataset(load_dataset(path))
split = paper_split(dataset, seed=seed)
model = bootstrap(dataset, INITIAL, examples=split.init, parser_passes=2, seed=seed)
best = showcase_problem(model, dataset, max_cells=max_cells)   # the most logical forms, |O| * K <= max_cells
assert best is not None, "no small problem in this dataset: raise max_cells"
assert len(INITIAL) == 6   # the six known attributes
example, problem = best
objects, classifiers = problem.object_ids, problem.classifiers
G = frozenset(o for o, t in zip(objects, problem.target.tolist()) if t)
print(f"\u201c{example.sentence}\u201d  G = {sorted(G)}")
print(f"{len(problem.logical_forms)} logical forms, {len(objects)} objects, classifiers {classifiers}")
for z, lp in zip(problem.logical_forms, problem.log_prior.tolist()):
    print(f"  P(z|x) = {math.exp(lp):.3f}  {z}")

# %% [markdown]
# ## Eq. 1 by brute force
#
# $P(w \mid O) = \prod_{o,c} p_{oc}^{w_{oc}} (1 - p_{oc})^{1 - w_{oc}}$ with
# $p_{oc} = \sigma(l_{oc})$, $l_{oc} = \theta_c \cdot \phi(o)$ (`problem.logits`); $z(w)$ is
# `gal_ppl.logic.evaluate(z, objects, truth)`. The loop visits every $(z, w)$ and keeps the
# joint mass of those with $z(w) = G$: $P(G, z \mid x, O)$ per form.

# %%
p = torch.sigmoid(problem.logits)          # p[o, c] = P(w_oc = 1 | o)
prior = problem.log_prior.exp()            # P(z | x)
cells = [(i, k) for i in range(len(objects)) for k in range(len(classifiers))]
joint = torch.zeros(len(problem.logical_forms))     # P(G, z | x, O)
w_mass = torch.zeros(len(objects), len(classifiers))  # P(G, w_oc = 1 | x, O)
for bits in itertools.product([0, 1], repeat=len(cells)):
    pw = 1.0
    truth = {}
    for (i, k), b in zip(cells, bits):
        pw *= float(p[i, k]) if b else 1.0 - float(p[i, k])
        truth[(classifiers[k], objects[i])] = bool(b)
    for j, z in enumerate(problem.logical_forms):
        if evaluate(z, objects, truth) == G:          # P(G | z, w) = [G = z(w)]
            joint[j] += float(prior[j]) * pw
            for (i, k), b in zip(cells, bits):
                if b:
                    w_mass[i, k] += float(prior[j]) * pw
brute_ll = math.log(float(joint.sum()))
print(f"brute force: log P(G|x,O) = {brute_ll:.6f} over {2 ** len(cells)} values of w")

# %% [markdown]
# The library's `exact` strategy computes the same number in closed form (for a conjunction
# with classifier set $S_z$: $\log P(G \mid z, O) = \sum_{o \in G} \sum_{c \in S_z} \log p_{oc}
# + \sum_{o \notin G} \log(1 - \prod_{c \in S_z} p_{oc})$), and `enum` by running the Pyro
# program below under `TraceEnum_ELBO`. The check: all three agree to 1e-9.

# %%
exact, enum = get_strategy("exact"), get_strategy("enum")
with torch.no_grad():
    post = exact.posterior(problem)
    enum_ll = float(enum.log_likelihood(problem))
print(f"exact: {float(post.log_likelihood):.6f}   enum: {enum_ll:.6f}   brute force: {brute_ll:.6f}")
assert abs(float(post.log_likelihood) - brute_ll) < 1e-9 and abs(enum_ll - brute_ll) < 1e-9

# %% [markdown]
# The story as a Pyro program: `gal_ppl.models.JointStory.model`, $z$ and every $w_{oc}$ an
# enumerated site and $G$ observed through `agreement`:

# %%
print(inspect.getsource(JointStory.model))

# %% [markdown]
# ## The E-step: posteriors
#
# $P(z \mid x, O, G) = P(G, z \mid x, O) / P(G \mid x, O)$ and
# $E[w_{oc} \mid x, O, G] = P(G, w_{oc} = 1 \mid x, O) / P(G \mid x, O)$; `exact.posterior`
# returns both (`post.z`, `post.w`). Checked to 1e-9.

# %%
brute_z = joint / joint.sum()
brute_w = w_mass / joint.sum()
for j, z in enumerate(problem.logical_forms):
    print(f"  P(z|x,O,G) brute {float(brute_z[j]):.4f}  exact {float(post.z[j]):.4f}   {z}")
assert torch.allclose(brute_z, post.z.to(brute_z), atol=1e-9)
assert torch.allclose(brute_w, post.w.to(brute_w), atol=1e-9)

# %% [markdown]
# ## The M-step: eqs. 8 and 9 are the gradient of $\log P(G \mid x, O)$
#
# The parser's gradient (eq. 8) is $E_{z \mid x,O,G}[\phi(x,z)] - E_{z \mid x}[\phi(x,z)]$; in
# the coordinates of the beam's scores $s_z = \beta \cdot \phi(x, z)$ it is
# $\partial \log P(G \mid x,O) / \partial s_z = P(z \mid x, O, G) - P(z \mid x)$, and the chain
# rule through $\phi$ gives eq. 8. Each classifier's gradient (eq. 9) is
# $\sum_o (E[w_{oc} \mid x,O,G] - p_{oc})\, \phi(o)$: per logit,
# $\partial \log P(G \mid x,O) / \partial l_{oc} = E[w_{oc} \mid x,O,G] - p_{oc}$.
# Autograd through the closed form gives both; checked against the posteriors to 1e-9.

# %%
scores = problem.log_prior.clone().requires_grad_(True)
logits = problem.logits.clone().requires_grad_(True)
ll = exact.log_likelihood(replace(problem, log_prior=torch.log_softmax(scores, 0), logits=logits))
ll.backward()
eq8 = post.z - prior
eq9 = post.w - p
print("d log P / d s_z:", [round(float(g), 4) for g in scores.grad])
print("eq. 8 (beam)   :", [round(float(g), 4) for g in eq8])
assert torch.allclose(scores.grad, eq8.to(scores.grad), atol=1e-9)
assert torch.allclose(logits.grad, eq9.to(logits.grad), atol=1e-9)

# %% [markdown]
# ## Online EM: one step on this example
#
# `OnlineEM.partial_fit` runs one Pyro `SVI` step: the guide's E-step is the strategy's
# posterior, the loss the expected complete-data log-likelihood, whose gradient is eqs. 8-9.
# A small step along the gradient raises $\log P(G \mid x, O)$ of the example it learned from
# (checked).

# %%
learner = OnlineEM(inference="exact", seed=seed, progress=False)
learner.partial_fit(model, dataset, [example])
after = model.problem(example.sentence, dataset.scene(example.scene), target=example.target).detach()
with torch.no_grad():
    new_ll = float(exact.log_likelihood(after))
print(f"log P(G|x,O): {brute_ll:.6f} before the step, {new_ll:.6f} after")
assert new_ll > brute_ll

# %% [markdown]
# ## Exercises
#
# Checked at this page's size by `tests/test_exercises.py`.
#
# 1. **A certain parser.** Replace the prior by a one-hot on the first form
#    (`replace(problem, log_prior=torch.tensor([0., -inf, ...]))`): then
#    $P(z \mid x, O, G) = P(z \mid x)$ and the eq. 8 gradient is zero.
# 2. **A certain classifier.** Make every classifier certain and right
#    (logits $+30$ on the objects of $G$, $-30$ elsewhere): a form that selects exactly $G$
#    then gets $P(G \mid z, O) \approx 1$, and $\log P(G \mid x, O) \approx \log \sum_{z: z(w)=G} P(z \mid x)$.
