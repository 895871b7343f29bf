"""The update without its parse, this checkout's learner against another checkout's, in ONE
process, passes alternating, with the bare closed-form step timed in the same process.

On a shared machine separate processes a minute apart differ by 20-40% (``update_side_by_side.py``
rounds); interleaving the two learners pass by pass in one process, on the same model, the same
parser and the same data, compares them under the same load. ``--base`` is a checkout (e.g.
``git worktree add /tmp/base <commit>``) whose learner modules (``gal_ppl/grounding/batch.py``,
``gal_ppl/learning/{batched,guide,mstep,optim}.py``) are loaded under other module names; the
rest (parser, kernel, program, bank) is this checkout's, so only the update path differs. The
paper split (seed 0) of the featurised dataset, the supervised start, pass 1 by this checkout
(adding the new words), then ``2 x --rounds`` passes alternating (this checkout first), the
schedule's clock carried across; each pass's CPU time minus its parse (``Parser.parse``, ``parse_many``
timed apart), per example; the medians, and both against ``training_speed.py``'s bare step::

    .venv/bin/python benchmarks/update_interleaved.py --base /tmp/base [DATA] [--batch-size 16] [--rounds 3]
"""

from __future__ import annotations

import importlib.util
import sys
import time
import types
from pathlib import Path

import torch
from _common import cli_parser, dataset
from parse_core import ParseClock  # (benchmarks/ is the script's folder, first on sys.path)

_HERE = Path(__file__).resolve().parent


def load_base(root: Path) -> dict[str, types.ModuleType]:
    """The base checkout's learner modules, each importing the others under their new names."""
    base = root / "gal_ppl"
    names = {"batch": "grounding/batch.py", "batched": "learning/batched.py", "optim": "learning/optim.py",
             "mstep": "learning/mstep.py", "guide": "learning/guide.py"}
    repl = [("from gal_ppl.grounding.batch import", "from _base_batch import"),
            ("from gal_ppl.learning.batched import", "from _base_batched import"),
            ("from gal_ppl.learning.optim import", "from _base_optim import"),
            ("from gal_ppl.learning.mstep import", "from _base_mstep import")]
    out = {}
    for key, rel in names.items():
        path = base / rel
        if not path.is_file():
            raise SystemExit(f"--base {root}: no {path} (a checkout with gal_ppl/learning/)")
        src = path.read_text()
        for a, b in repl:
            src = src.replace(a, b)
        mod = types.ModuleType(f"_base_{key}")
        mod.__file__ = str(path)
        sys.modules[mod.__name__] = mod
        exec(compile(src, str(path), "exec"), mod.__dict__)  # noqa: S102  a checkout's own source, by path
        out[key] = mod
    return out


def main(args) -> None:
    import tempfile

    torch.set_num_threads(1)
    import pyro

    pyro.enable_validation(False)
    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.ccg import Parser
    from gal_ppl.data.io import load_dataset
    from gal_ppl.experiments.splits import INITIAL, paper_split
    from gal_ppl.joint import JointModel
    from gal_ppl.learning import OnlineEM
    from gal_ppl.models.program import StackedRows
    from gal_ppl.perception import featurize_dataset

    old = load_base(Path(args.base))
    spec = importlib.util.spec_from_file_location("training_speed", _HERE / "training_speed.py")
    assert spec is not None and spec.loader is not None
    ts = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(ts)
    args.data = dataset(args.data)
    data = featurize_dataset(load_dataset(args.data), progress=False)
    split = paper_split(data, seed=0)
    torch.manual_seed(0)
    with tempfile.TemporaryDirectory() as tmp:
        bootstrap(data, INITIAL, examples=split.init, seed=0).save(Path(tmp) / "init")
        model = JointModel.load(Path(tmp) / "init")
    parses = ParseClock(Parser)  # Parser.parse and parse_many (this checkout's learner parses a minibatch at once)

    state: dict = {}
    res: dict[str, list[float]] = {"this": [], "base": []}
    made = OnlineEM.make_svi

    def make_svi(self, *a, **k):
        state["this"] = made(self, *a, **k)
        return state["this"]

    def callback(k, m, stats):
        now = time.process_time()
        if k >= 1:
            res[state["which"]].append(1e3 * (now - state["t0"] - parses.seconds) / len(split.train))
        if "base" not in state:
            loss = old["guide"].EMLoss()
            optim = old["mstep"].MStepOptim([old["mstep"].ScheduledSGD(0.1, 1e-5)], loss, start=0,
                                            rows=StackedRows(m))
            state["base"] = old["mstep"].EMSVI(old["batched"].BatchedProgram(m), old["guide"].EMGuide("exact"),
                                               optim, loss)
        state["which"] = "this" if k % 2 == 0 else "base"
        state["base"].optim.t = state["this"].optim.t   # one schedule clock
        state["current"] = state[state["which"]]
        parses.lap()
        state["t0"] = time.process_time()

    step_batch = OnlineEM.step_batch

    def stepped(self, svi, lessons):
        out = step_batch(self, state.get("current", svi), lessons)
        if state.get("current") is not None and state["current"] is not svi:
            svi.optim.t = state["current"].optim.t
        return out

    OnlineEM.make_svi, OnlineEM.step_batch = make_svi, stepped
    try:
        with parses:
            OnlineEM(inference="exact", passes=1 + 2 * args.rounds, progress=False, seed=0, callback=callback,
                     batch_size=args.batch_size).fit(model, data, split.train)
    finally:
        OnlineEM.make_svi, OnlineEM.step_batch = made, step_batch
    bare, n = ts.bare_numpy_steps(model, data, split.train)
    med = {k: sorted(v)[len(v) // 2] for k, v in res.items()}
    for k in ("base", "this"):
        print(f"B={args.batch_size} {k:4s}: update without its parse, per pass "
              + " ".join(f"{x:.3f}" for x in res[k]) + f" ms/example, median {med[k]:.3f} "
              f"= {med[k] / (1e3 * bare):.2f}x the bare step")
    print(f"B={args.batch_size} bare closed-form step (numpy, {n} conjunctive examples): {1e3 * bare:.3f} ms/example; "
          f"this / base {med['this'] / med['base']:.3f}")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    ap.add_argument("data", nargs="?", default=None, help="dataset folder (default: the cached toys benchmark)")
    ap.add_argument("--base", required=True, help="another checkout (its gal_ppl/learning/ modules)")
    ap.add_argument("--batch-size", type=int, default=16)
    ap.add_argument("--rounds", type=int, default=3)
    main(ap.parse_args())
