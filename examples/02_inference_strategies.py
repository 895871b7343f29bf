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
# # Inference strategies side by side: enum, exact and MC-SAT
#
# Every strategy answers the same questions about the joint model (eq. 1)
#
# $$P(G \mid x, O) = \sum_z \sum_w P(z \mid x)\, P(w \mid O)\, P(G \mid z, w)$$
#
# - the log-likelihood $\log P(G \mid x, O)$ of the pointed-at set $G$;
# - the posterior over the parser's beam, $P(z \mid x, O, G) \propto P(z \mid x)\, P(G \mid z, O)$,
#   and the classifier marginals $P(w_{oc} = 1 \mid x, O, G)$ (the E-step of online EM).
#
# They compute them differently:
#
# - `enum`: the Pyro story (`gal_ppl.models.JointStory`: $z$ and every $w_{oc}$ an enumerated
#   site) under `TraceEnum_ELBO`; the reference.
# - `exact`: the closed form for forms $\lambda x.\varphi(x)$ that factorise over objects; for a
#   conjunction with classifier set $S_z$
#   $$\log P(G \mid z, O) = \sum_{o \in G} \sum_{c \in S_z} \log p_{oc}
#     + \sum_{o \notin G} \log\Big(1 - \prod_{c \in S_z} p_{oc}\Big)$$
#   and $P(w_{oc} = 1 \mid x,O,G) = p_{oc} + \partial \log P(G \mid x,O) / \partial l_{oc}$
#   (Fisher's identity).
# - `mcsat`: MC-SAT (Poon & Domingos 2006) on the weighted CNF of the problem; marginals are
#   sample frequencies, so their error falls like $1/\sqrt{\mathrm{ESS}}$.
#
# Part two leaves the paper's forms for **forms that couple objects**
# (`λx.∃y.left_of(x,y) ∧ color(y,red)`): there `exact` conditions on the shared atoms,
# `enum:story=relational` runs the relational Pyro story, and MC-SAT runs one chain per form.
# See [inference](../inference.md) and [MC-SAT](../mcsat.md) for which number comes from which estimator.

# %% tags=["parameters"]
out = "gal-inference"  # output folder
data = None  # an existing dataset folder; None: render one into OUT/data
model_dir = None  # a trained model folder; None: bootstrap one
scenes = 6  # scenes to render without --data (the full run: 12)
samples = [30, 100, 300]  # MC-SAT sample counts for the error curve (the full run: 30,...,3000)
seeds = 1  # MC-SAT seeds per sample count (the full run: 3)
seed = 0  # seed of the rendering and the bootstrap
family = "mixed"  # family of coupling forms for part two: exists, relation or mixed
objects = 5  # objects per generated problem (part two; the full run: 6)
problems = 2  # generated problems (part two; the full run: 4)

# %% tags=["remove-cell"]
# Run as a script, the command line sets the parameters above (--help lists them).
# ruff: noqa: E402 - a notebook imports in the cell that first needs a name
import builtins

if not hasattr(builtins, "__IPYTHON__"):
    from _cli import command_line

    command_line(globals(), smoke={"scenes": 6, "samples": [30, 100, 300], "seeds": 1, "objects": 5,
                                   "problems": 2})

# %%
import io
import math
import time
from pathlib import Path

import matplotlib
import torch

from gal_ppl.bootstrap import bootstrap
from gal_ppl.data.files import atomic_write_bytes
from gal_ppl.data.io import load_dataset
from gal_ppl.experiments.compare import compare_strategies
from gal_ppl.experiments.splits import INITIAL
from gal_ppl.grounding.families import family_forms, generate_problem
from gal_ppl.inference import get_strategy
from gal_ppl.joint import JointModel
from gal_ppl.perception import featurize_dataset
from gal_ppl.synth.benchmark import ensure_benchmark
from gal_ppl.viz import show_picture, showcase_problem

matplotlib.use("Agg")   # figures are written as PNG files (and shown inline in a notebook)
import matplotlib.pyplot as plt

torch.set_num_threads(1)
out = Path(out)
out.mkdir(parents=True, exist_ok=True)


def save_figure(fig, path):
    """Write the figure atomically; in a notebook it shows inline as well."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    atomic_write_bytes(path, buf.getvalue())
    plt.close(fig)
    show_picture(path)


# %% [markdown]
# ## One problem
#
# A bootstrapped model and the example with the largest beam among those it can pose
# (`gal_ppl.viz.showcase_problem`: the most logical forms, then the most objects).

# %%
path = Path(data) if data else ensure_benchmark(out / "data", scenes, seed, progress=False)
dataset = featurize_dataset(load_dataset(path))
model = JointModel.load(model_dir) if model_dir else bootstrap(dataset, INITIAL, parser_passes=2, seed=seed)
best = showcase_problem(model, dataset)   # the example whose beam has the most logical forms
if best is None:
    raise SystemExit("no example the model can parse; train a model first (--model-dir)")
example, problem = best
print(f"example {example.id}: \u201c{example.sentence}\u201d, G = {list(example.target)}")
print(f"  {len(problem.logical_forms)} logical forms, {problem.num_objects} objects, "
      f"classifiers {problem.classifiers}")

# %% [markdown]
# ## Three strategies, one answer
#
# Each strategy's `posterior(problem)`; the table shows its log-likelihood, its time and its
# largest difference from `exact` on $P(z \mid x,O,G)$ and $P(w \mid x,O,G)$.

# %%
def timed(fn, repeat: int = 3):
    """``(result, best seconds of repeat)``."""
    best_s, res = float("inf"), None
    for _ in range(repeat):
        t = time.perf_counter()
        res = fn()
        best_s = min(best_s, time.perf_counter() - t)
    return res, best_s


strategies = {"enum": get_strategy("enum"), "exact": get_strategy("exact"),
              "mcsat": get_strategy("mcsat", num_samples=1000, seed=seed)}
results = {}
with torch.no_grad():
    for name, s in strategies.items():
        results[name] = timed(lambda: s.posterior(problem), repeat=1 if name == "mcsat" else 3)
ref = results["exact"][0]
print(f"{'strategy':<8} {'log P(G|x,O)':>13} {'time':>10}  max|Δz|   max|Δw| vs exact")
for name, (post, secs) in results.items():
    dz = float((post.z - ref.z).abs().max())
    dw = float((post.w - ref.w).abs().max()) if ref.w.numel() else 0.0
    print(f"{name:<8} {float(post.log_likelihood):>13.6f} {secs * 1000:>8.2f} ms  {dz:.2e}  {dw:.2e}")

# %% [markdown]
# `enum` and `exact` are both exact: their log-likelihoods agree to 1e-6 (checked here).

# %%
assert abs(float(results["enum"][0].log_likelihood) - float(ref.log_likelihood)) < 1e-6

# %%
print("P(z | x, O, G) over the beam (prior P(z|x) in brackets):")
prior = problem.log_prior.exp()
for i in torch.argsort(ref.z, descending=True)[:5].tolist():
    row = "  ".join(f"{n} {float(results[n][0].z[i]):.3f}" for n in results)
    print(f"  [{float(prior[i]):.3f}] {row}   {problem.logical_forms[i]}")
print("\nP(w[o, c] = 1 | x, O, G) from exact (prior p_oc in brackets):")
p = torch.sigmoid(problem.logits)
for o, oid in enumerate(problem.object_ids):
    cells = "  ".join(f"{c} {float(ref.w[o, k]):.2f} [{float(p[o, k]):.2f}]" for k, c in enumerate(problem.classifiers))
    print(f"  {oid}{'*' if bool(problem.target[o]) else ' '} {cells}")
print("  (* = pointed at)")

# %% [markdown]
# ## MC-SAT's error against the number of samples
#
# All components sampled, none solved exactly; the grey line is $\propto 1/\sqrt{n}$.

# %%
curve = []
for n in samples:
    errs, secs = [], []
    for s in range(seeds):
        mc = get_strategy("mcsat", num_samples=n, burn_in=50, exact_components=False, seed=s)
        t = time.perf_counter()
        post = mc.posterior(problem)
        secs.append(time.perf_counter() - t)
        errs.append(float(torch.cat([(post.z - ref.z).abs().flatten(), (post.w - ref.w).abs().flatten()]).max()))
    curve.append((n, sum(errs) / len(errs), sum(secs) / len(secs)))
    print(f"  {n:>6} samples: error {curve[-1][1]:.4f}  ({curve[-1][2]:.2f} s)")
ns = [c[0] for c in curve]
fig, ax = plt.subplots(figsize=(5.5, 4))
ax.loglog(ns, [max(c[1], 1e-6) for c in curve], "o-", label="MC-SAT, max |marginal error|")
ax.loglog(ns, [curve[0][1] * (ns[0] / n) ** 0.5 for n in ns], "--", color="grey", label=r"$\propto 1/\sqrt{n}$")
ax.set_xlabel("samples n")
ax.set_ylabel("max error of P(z), P(w) vs exact")
ax.set_title(f"\u201c{example.sentence}\u201d", fontsize=9)
ax.legend()
fig.tight_layout()
save_figure(fig, out / "mcsat_error.png")

# %% [markdown]
# ## Part two: forms that couple objects
#
# The generated family's forms, and each strategy's mean log-likelihood, time and largest
# marginal error against `exact` (`compare_strategies`, the API behind `gal compare`).
# `rao_blackwell=false` is the old single chain over $(z, w)$: it fails on these forms and its
# diagnostics say so (`converged` 0 of the problems).

# %%
n = 100
specs = ["exact", "enum:story=relational", f"mcsat:num_samples={n}",
         f"mcsat:num_samples={n},proposal=prior", f"mcsat:num_samples={n},rao_blackwell=false"]
print(f"== forms that couple objects: family {family!r}, {objects} objects, {problems} problems ==")
for f in family_forms(family):
    print(f"  {f}")
print("the same from the command line:\n  .venv/bin/gal compare --family "
      f"{family} --objects {objects} --problems {problems} --seed {seed} --inference "
      + " ".join(f'"{s}"' for s in specs) + " --plot coupled.png")
rows = {s: [] for s in specs}
for k in range(problems):
    for r in compare_strategies(generate_problem(family, objects, seed=seed + k), specs, reference="exact"):
        rows[r.spec].append(r)
print(f"\n{'strategy':<42} {'log P(G|x,O)':>13} {'time':>9} {'max err':>8} {'R-hat':>6} {'log-se':>7} converged")
for spec, rs in rows.items():
    ok = [r for r in rs if r.error is None]
    if not ok:
        print(f"{spec:<42} failed: {rs[0].error}")
        continue
    err = max((r.error_max for r in ok if r.error_max is not None), default=0.0)
    rh = [r.rhat for r in ok if r.rhat is not None and not math.isnan(r.rhat)]
    se = [x for x in (r.diagnostics.get("log_likelihood_se") for r in ok) if isinstance(x, float)]
    conv = [r.diagnostics.get("converged") for r in ok if "converged" in r.diagnostics]
    print(f"{spec:<42} {sum(r.log_likelihood for r in ok) / len(ok):>13.6f} "
          f"{sum(r.seconds for r in ok) / len(ok) * 1000:>7.1f}ms {err:>8.4f} "
          f"{(f'{max(rh):.2f}' if rh else '-'):>6} {(f'{max(se):.4f}' if se else '-'):>7} "
          f"{('-' if not conv else f'{sum(map(bool, conv))}/{len(conv)}')}")
print("(mean log P(G|x,O) and time per problem, max error of the z/w marginals against exact;\n"
      " R-hat of the proposal chains, log-se the standard error of the log P(G) estimate)")
single = [r for r in rows[specs[-1]] if r.error is None and "converged" in r.diagnostics]
assert single and not any(r.diagnostics["converged"] for r in single)   # the single chain: converged 0 of them

# %% [markdown]
# The relational story under `enum` is exact as well: it agrees with `exact` to 1e-6 on every
# problem (checked here).

# %%
for a, b in zip(rows["exact"], rows["enum:story=relational"]):
    assert a.error is None and b.error is None and abs(a.log_likelihood - b.log_likelihood) < 1e-6

# %%
fig, ax = plt.subplots(figsize=(6, 4))
for spec, rs in rows.items():
    pts = [(r.seconds, max(r.error_max, 1e-16)) for r in rs if r.error is None and r.error_max is not None]
    if pts:
        ax.scatter(*zip(*pts), label=spec, s=20)
ax.set_xscale("log")
ax.set_yscale("log")
ax.set_xlabel("seconds per problem")
ax.set_ylabel("max |marginal error| vs exact")
ax.set_title(f"family {family}, {objects} objects", fontsize=9)
ax.legend(fontsize=7)
fig.tight_layout()
save_figure(fig, out / "coupled_compare.png")

# %% [markdown]
# ## Exercises
#
# Checked at this page's size by `tests/test_exercises.py`.
#
# 1. **Swap the strategy.** Replace `get_strategy("enum")` by `get_strategy("enum:story=collapsed")`
#    (the story with $w$ summed out): the same $\log P(G \mid x, O)$ as `exact`, to 1e-6.
# 2. **More samples.** Run MC-SAT with `num_samples=3000` instead of 30 (same seed): its
#    largest marginal error against `exact` is smaller.
# 3. **Change the beam.** Set `model.beam = 1` before posing the problem: one logical form, so
#    every strategy's $P(z \mid x, O, G)$ is `[1.]`.
