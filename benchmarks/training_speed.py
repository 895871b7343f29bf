"""Cost of the online learner's update on a real dataset, split into parsing and the rest.

The paper split (seed 0) of a featurised dataset (default: the toys benchmark), the supervised
start on the paper's initial attributes (as ``gal experiment paper``'s bootstrap task makes it),
then ``--passes`` passes of exact online EM through Pyro (``OnlineEM``: one ``SVI.step`` per
minibatch of ``--batch-size`` lessons; several sizes give one run each, from the same start).
``Parser.parse`` and ``Parser.parse_many`` (the minibatch's sentences in one call) are
wrapped in a timer, so the time of a pass (the process's CPU time by default, which other
jobs on a shared machine disturb less than wall time; the first pass includes adding the new
words) is split into parsing and everything else (the grounding
problems, the objective, autograd's backward, the M-step): the part this benchmark is for.

``--bare`` also times, in the same process, the **bare closed-form exact step** in numpy (no
torch, no autograd) on the same training examples: per example ``log P(G|x,O)``, ``q(z)``,
``q(w)`` of a conjunctive beam, the gradients ``J^T q(z)`` for θ (``J`` the Jacobian of
``log P(z|x)``, computed beforehand and not timed) and ``Σ_o (q(w_oc) − p_oc) x_o`` for the
classifiers, and the SGD step on them: the compute floor of an update, against which the
learner's per-example cost (parse excluded) is reported as a ratio.

Pyro's validation is turned off for the run unless ``--pyro-validation`` (Pyro's default is on,
and so it is in ``gal demo`` and ``gal experiment``; the learner's own program is stepped with it
off either way since docs/experiments.md section (70), so the flag matters for a tree before it).

``--save FILE`` writes the trained weights (parser and classifiers, float64) for ``--compare
FILE``, which prints the largest difference to weights saved before. The last line of each run
scales the per-update costs of passes 2+ to the updates of ``gal experiment paper``::

    .venv/bin/python benchmarks/training_speed.py [DATA] [--passes 3] [--batch-size 1 16] [--bare]
"""

from __future__ import annotations

import time
from pathlib import Path

import torch
from _common import cli_parser, dataset
from parse_core import ParseClock  # (benchmarks/ is the script's folder, first on sys.path)


def weights(model) -> dict[str, torch.Tensor]:
    out = {"parser": model.parser.weights.detach().clone()}
    for name, t in model.bank.named_parameters().items():
        out[name] = t.detach().clone()
    return out


_PARTS = [("EMSVI.step (one update)", 0), ("EMLoss.differentiable_loss (forward)", 1),
          ("BatchedProgram (the minibatch program)", 2), ("Parser.parse_many (the minibatch parsed)", 3),
          ("BatchedProgram._log_prior", 3), ("BatchedProgram._logits", 3),
          ("ProblemBatch.log_likelihood", 3),
          ("JointModel.problems (other programs)", 2), ("ParseResult.log_probs", 3),
          ("ClassifierBank.logits", 3), ("EMLoss._batch_loss (objective)", 2),
          ("ProblemBatch.from_problems", 3), ("Tensor.backward", 1), ("MStepOptim.step_named (M-steps)", 1)]


def _breakdown() -> dict:
    """Wrap the update's parts in wall-clock accumulators (about 1 us each of overhead)."""
    import collections

    from gal_ppl.ccg import Parser
    from gal_ppl.ccg.result import ParseResult
    from gal_ppl.grounding.batch import ProblemBatch
    from gal_ppl.joint import JointModel
    from gal_ppl.learning.batched import BatchedProgram
    from gal_ppl.learning.guide import EMLoss
    from gal_ppl.learning.mstep import EMSVI, MStepOptim
    from gal_ppl.perception import ClassifierBank

    acc: collections.Counter = collections.Counter()
    undo = []
    targets = [(EMSVI, "step"), (EMLoss, "differentiable_loss"), (BatchedProgram, "__call__"), (Parser, "parse_many"),
               (BatchedProgram, "_log_prior"), (BatchedProgram, "_logits"), (ProblemBatch, "log_likelihood"),
               (JointModel, "problems"), (ParseResult, "log_probs"),
               (ClassifierBank, "logits"), (EMLoss, "_batch_loss"), (ProblemBatch, "from_problems"),
               (torch.Tensor, "backward"), (MStepOptim, "step_named")]
    for (owner, name), (label, _) in zip(targets, _PARTS):
        raw = owner.__dict__[name]
        f = getattr(owner, name)
        if isinstance(raw, classmethod):
            f = raw.__func__

        def timed(*a, _f=f, _label=label, **k):
            t = time.perf_counter_ns()
            try:
                return _f(*a, **k)
            finally:
                acc[_label] += time.perf_counter_ns() - t
        setattr(owner, name, classmethod(timed) if isinstance(raw, classmethod) else timed)
        undo.append(lambda owner=owner, name=name, raw=raw: setattr(owner, name, raw))
    return {"acc": acc, "undo": undo}


def bare_numpy_steps(model, data, examples, repeat: int = 3) -> tuple[float, int]:
    """Seconds per example of the bare closed-form exact step in numpy (see the module
    docstring), best of ``repeat`` sweeps over the examples whose beams are conjunctions of
    positive literals; returns ``(seconds per example, examples timed)``."""
    import numpy as np

    from gal_ppl.grounding import compile_beam
    from gal_ppl.joint import scene_features

    chans = sorted(set(model.bank.channels))
    prepared = []
    for ex in examples:
        scene = data.scene(ex.scene)
        feats = scene_features(scene, chans)
        problem = model.problem(ex.sentence, scene, target=ex.target, features=feats)
        if problem is None or problem.relations:
            continue
        beam = compile_beam(problem)
        if beam.general or any(-1 in row for row in beam.sign_rows):
            continue
        result = model.parser.parse(ex.sentence, beam=model.beam)
        jac = torch.autograd.functional.jacobian(lambda w: result.log_probs(w), model.parser.weights.detach())
        xs = []
        for c in problem.classifiers:
            ch = model.bank.channel_of[c]
            xs.append(model.bank.standardise(ch, feats[ch], dtype=torch.float64).numpy())
        prepared.append((problem.log_prior.detach().numpy().copy(), problem.logits.detach().numpy().copy(),
                         np.array(beam.sign_rows, dtype=np.float64).reshape(len(beam.sign_rows), -1),
                         problem.target.numpy(), jac.numpy(), xs,
                         [np.zeros(x.shape[1]) for x in xs], np.zeros(jac.shape[1])))
    if not prepared:
        return float("nan"), 0

    def step(lp, logits, pos, g, jac, xs, betas, theta, lr=0.1):
        ls_p = -np.logaddexp(0.0, -logits)                      # log sigmoid
        log_t = pos @ ls_p.T                                    # (N, M)
        with np.errstate(divide="ignore"):
            log_f = np.log(-np.expm1(np.minimum(log_t, -1e-300)))
        per = np.where(g[None, :], log_t, log_f).sum(1)
        joint = lp + per
        top = joint.max()
        ll = top + np.log(np.exp(joint - top).sum())
        qz = np.exp(joint - ll)
        p = np.exp(ls_p)
        # q(w_oc): in G, every form using c forces w; outside G, Bayes on "not all true"
        pt = np.exp(log_t)
        out_w = np.where(pos[:, None, :] > 0, p[None] * (1 - pt[:, :, None] / np.maximum(p[None], 1e-300))
                         / np.maximum(1 - pt[:, :, None], 1e-300), p[None])      # (N, M, K)
        qw_z = np.where(g[None, :, None], np.where(pos[:, None, :] > 0, 1.0, p[None]), out_w)
        qw = np.einsum("n,nmk->mk", qz, qw_z)
        theta += lr * (jac.T @ qz)
        for k, x in enumerate(xs):
            betas[k] += lr * ((qw[:, k] - p[:, k]) @ x)
        return ll

    best = float("inf")
    for _ in range(repeat):
        t = time.process_time()
        for args in prepared:
            step(*args)
        best = min(best, (time.process_time() - t) / len(prepared))
    return best, len(prepared)


def paper_updates(data_path: str, data) -> int:
    """How many online EM updates ``gal experiment paper`` (default configuration) makes: every
    training task's passes times its training examples, from the experiment's own plan."""
    import tempfile

    from gal_ppl.experiments.paper import PaperConfig, plan

    with tempfile.TemporaryDirectory() as tmp:
        _, stage2, _ = plan(PaperConfig(data=data_path), data, Path(tmp))
    return sum(t["passes"] * len(t["train_ids"]) for t in stage2 if t["kind"] == "train")


def budget(data_path: str, data, rest_ms: float, parse_ms: float, wall_s: float = 60.0, cores: int = 2) -> None:
    """What the measured per-update costs mean for ``gal experiment paper``: its updates times
    the cost of an update without its parse, and with it, against ``wall_s`` on ``cores`` cores
    (a lower bound on the experiment's CPU time: evaluation and the supervised starts come on top)."""
    n = paper_updates(data_path, data)
    have = wall_s * cores
    rest, total = n * rest_ms / 1e3, n * (rest_ms + parse_ms) / 1e3
    print(f"gal experiment paper makes {n} updates (examples visited): at {rest_ms:.3f} ms an update "
          f"without its parse that is {rest:.0f} core-s ({rest / have:.2f}x the {have:.0f} core-s of "
          f"{wall_s:.0f} s on {cores} cores); with the parse {total:.0f} core-s ({total / have:.2f}x), "
          "before evaluation and the supervised starts")


def run_one(args, data, split, init_dir, batch_size: int, clock) -> dict:
    """One training run from the saved supervised start; per-pass costs and the weights."""
    from gal_ppl.ccg import Parser
    from gal_ppl.joint import JointModel
    from gal_ppl.learning import OnlineEM

    model = JointModel.load(init_dir)
    per_pass = []
    started = [0.0]
    parses = ParseClock(Parser, clock)  # Parser.parse and parse_many (a minibatch's sentences in one call)

    def callback(k, m, stats):
        now = clock()
        per_pass.append((now - started[0], parses.lap()[0], stats.updates, len(split.train)))
        started[0] = clock()

    parts = _breakdown() if args.breakdown else None
    try:
        with parses:
            learner = OnlineEM(inference="exact", passes=args.passes, progress=False, seed=0, callback=callback,
                               batch_size=batch_size)
            parses.lap()
            started[0] = clock()
            learner.fit(model, data, split.train)
    finally:
        for undo in reversed((parts or {}).get("undo", [])):
            undo()
    print(f"batch size {batch_size}: {args.passes} passes of exact online EM (EMSVI); {args.clock} time")
    print(f"{'pass':>4} {'updates':>8} {'s':>7} {'ms/example':>11} {'parse ms':>9} {'rest ms':>8}")
    for k, (sec, parse, updates, n) in enumerate(per_pass):
        print(f"{k + 1:>4} {updates:>8} {sec:7.2f} {1e3 * sec / n:11.3f} {1e3 * parse / n:9.3f} "
              f"{1e3 * (sec - parse) / n:8.3f}")
    later = per_pass[1:] or per_pass
    lsec, lparse, ln = (sum(p[i] for p in later) for i in (0, 1, 3))
    print(f"passes 2+: {1e3 * lsec / ln:.3f} ms/example, of which parsing {1e3 * lparse / ln:.3f}, "
          f"the rest {1e3 * (lsec - lparse) / ln:.3f}")
    budget(args.data, data, 1e3 * (lsec - lparse) / ln, 1e3 * lparse / ln)
    if parts:
        n = sum(p[3] for p in per_pass)
        print("where the time goes (all passes, per example, wall clock, nested parts indented):")
        for label, depth in _PARTS:
            print(f"  {'  ' * depth}{label:{40 - 2 * depth}s} {parts['acc'][label] / 1e3 / n:8.1f} us")
    return {"batch_size": batch_size, "rest_ms": 1e3 * (lsec - lparse) / ln, "parse_ms": 1e3 * lparse / ln,
            "weights": weights(model), "model": model}


def main(args) -> None:
    import tempfile

    torch.set_num_threads(1)
    import pyro

    # off by default, as before; --pyro-validation keeps Pyro's default (on, as in gal demo and
    # gal experiment), under which the learner turns it off for its own program's steps
    pyro.enable_validation(bool(args.pyro_validation))
    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.data.io import load_dataset
    from gal_ppl.experiments.splits import INITIAL, paper_split
    from gal_ppl.perception import featurize_dataset

    args.data = dataset(args.data)
    data = featurize_dataset(load_dataset(args.data), progress=False)
    split = paper_split(data, seed=0)
    torch.manual_seed(0)
    clock = time.process_time if args.clock == "cpu" else time.perf_counter
    print(f"{args.data}: paper split, {len(split.init)} supervised, {len(split.train)} training examples")
    with tempfile.TemporaryDirectory() as tmp:
        init_dir = Path(tmp) / "init"
        bootstrap(data, INITIAL, examples=split.init, seed=0).save(init_dir)
        runs = [run_one(args, data, split, init_dir, b, clock) for b in args.batch_size]
    if args.bare:
        sec, n = bare_numpy_steps(runs[-1]["model"], data, split.train)
        print(f"bare closed-form exact step (numpy, no autograd; {n} conjunctive examples): "
              f"{1e3 * sec:.3f} ms/example")
        for r in runs:
            print(f"batch size {r['batch_size']}: training cost per example (parse excluded) "
                  f"{r['rest_ms']:.3f} ms = {r['rest_ms'] / (1e3 * sec):.2f}x the bare step")
    w = runs[0]["weights"]
    if args.save:
        torch.save(w, args.save)
        print(f"weights written to {args.save}")
    if args.compare:
        ref = torch.load(args.compare, weights_only=True)
        if ref.keys() != w.keys():
            print(f"DIFFERENT parameter sets: {sorted(set(ref) ^ set(w))}")
        else:
            diff = max(float((ref[k] - w[k]).abs().max()) if ref[k].shape == w[k].shape else float("inf")
                       for k in w)
            print(f"max |w - w_ref| over {len(w)} tensors: {diff:.3e}")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    ap.add_argument("data", nargs="?", default=None, help="dataset folder (default: the cached toys benchmark)")
    ap.add_argument("--passes", type=int, default=3)
    ap.add_argument("--batch-size", type=int, nargs="+", default=[1], metavar="B",
                    help="lessons per update; several sizes: one run each (default 1)")
    ap.add_argument("--bare", action="store_true",
                    help="also time the bare closed-form exact step in numpy (the compute floor)")
    ap.add_argument("--clock", choices=["cpu", "wall"], default="cpu",
                    help="process CPU time (default: steadier on a shared machine) or wall time")
    ap.add_argument("--breakdown", action="store_true",
                    help="also time the parts of an update (wall clock, with a little overhead)")
    ap.add_argument("--pyro-validation", action="store_true",
                    help="leave Pyro's validation on (its default, and gal's) instead of turning it off")
    ap.add_argument("--save", metavar="FILE", help="write the trained weights here")
    ap.add_argument("--compare", metavar="FILE", help="compare the trained weights with these")
    main(ap.parse_args())
