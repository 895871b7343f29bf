"""Where the wall time of one ``gal experiment paper`` run goes, per process and per phase.

Runs the paper protocol (Figure 4 by default: ``--skip figure6 --skip synonyms``) once with
``--python`` (this checkout's by default, or another installation's, e.g. commit 6283193's own
environment) under a tracer: a ``sitecustomize`` module on ``PYTHONPATH`` that every process
of the run loads (the parent and the spawned workers) and that stamps the wall clock and the
process's CPU time at its start, when the experiment's modules are imported, and at the start
and end of each phase (``load_dataset``, ``featurize_dataset``, the supervised start, each
training run and its ``OnlineEM.fit``, every per-pass test evaluation, the analyses, the
vision-only baseline, the figures, the report). It prints each process's timeline (so the
start-up, the waits for workers and the unbalanced tail show) and a table of the run's
core-seconds by phase. ``--analyse DIR...`` reads traces written before instead (each DIR
holds one run's ``t.<pid>`` files; with ``GAL_TRACE_DIR=D`` in the environment of any command
that starts ``gal experiment``, e.g. ``benchmarks/protocol_speed.py``, every run writes its
own ``D/run-*`` folder)::

    .venv/bin/python benchmarks/protocol_phases.py [--python PY] [--data DIR] [--runs 10] [--jobs 2]
    .venv/bin/python benchmarks/protocol_phases.py --analyse D/run-A D/run-B
    .venv/bin/python benchmarks/protocol_phases.py --demo [--python PY] [--home HOME]   # gal demo instead

The tracer adds a few microseconds per wrapped call (a few thousand calls a run). The
installation's ``gal_ppl`` is compiled to bytecode first (``protocol_demo.compile_package``).
"""

from __future__ import annotations

import collections
import glob
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from _common import add_data, add_protocol, cli_parser

TRACER = r'''
import os, sys, time, json, functools, inspect, importlib.abc
if (os.environ.get("GAL_TRACE_DIR") and not os.environ.get("GAL_TRACE")
        and ("experiment" in sys.argv or "demo" in sys.argv)):
    _d = os.path.join(os.environ["GAL_TRACE_DIR"], f"run-{time.time_ns()}-{os.getpid()}")
    os.makedirs(_d, exist_ok=True)
    os.environ["GAL_TRACE"] = os.path.join(_d, "t")     # inherited by the spawned workers
    with open(os.path.join(_d, "exe"), "w") as f:
        f.write(sys.executable)
LOG = os.environ.get("GAL_TRACE")
if LOG:
    _f = open(f"{LOG}.{os.getpid()}", "a")
    def log(ev, **kw):
        _f.write(json.dumps({"t": time.time(), "cpu": time.process_time(), "pid": os.getpid(), "ev": ev, **kw}) + "\n")
        _f.flush()
    log("start")
    import atexit
    atexit.register(lambda: log("exit"))
    TARGETS = {
        "gal_ppl.experiments.tasks": ["dataset", "run_bootstrap", "run_train", "run_vision", "evaluate_ids"],
        "gal_ppl.experiments.paper": ["run_paper", "execute"],
        "gal_ppl.experiments.executors": ["LocalExecutor.start"],
        "gal_ppl.experiments.figures": ["write_all"],
        "gal_ppl.experiments.report": ["write_report"],
        "gal_ppl.experiments.analysis": ["constant_meanings", "classifier_accuracy", "figure5_table"],
        "gal_ppl.perception": ["featurize_dataset"],
        "gal_ppl.data.io": ["load_dataset"],
        "gal_ppl.joint": ["JointModel.load", "JointModel.save"],
        "gal_ppl.learning.online_em": ["OnlineEM.fit"],
        "gal_ppl.inference.learning.online_em": ["OnlineEM.fit"],
    }
    def wrap(fn, name):
        @functools.wraps(fn)
        def w(*a, **k):
            task = a[0].get("name") if a and isinstance(a[0], dict) else None
            log("begin", fn=name, task=task)
            try:
                return fn(*a, **k)
            finally:
                log("end", fn=name, task=task)
        return w
    class Finder(importlib.abc.MetaPathFinder):
        def find_spec(self, fullname, path, target=None):
            if fullname not in TARGETS:
                return None
            for f in sys.meta_path:
                spec = None if f is self or not hasattr(f, "find_spec") else f.find_spec(fullname, path, target)
                if spec is not None:
                    break
            else:
                return None
            orig = spec.loader.exec_module
            def exec_module(module, orig=orig):
                orig(module)
                log("imported", mod=fullname)
                for n in TARGETS[fullname]:
                    obj, parts = module, n.split(".")
                    for p in parts[:-1]:
                        obj = getattr(obj, p, None)
                    if obj is None or not hasattr(obj, parts[-1]):
                        continue
                    raw = inspect.getattr_static(obj, parts[-1])
                    if isinstance(raw, (classmethod, staticmethod)):
                        setattr(obj, parts[-1], type(raw)(wrap(raw.__func__, f"{fullname}:{n}")))
                    else:
                        setattr(obj, parts[-1], wrap(raw, f"{fullname}:{n}"))
            spec.loader.exec_module = exec_module
            return spec
    sys.meta_path.insert(0, Finder())
'''

#: the long phases shown on the timeline (the per-pass evaluations are many and short: totals only)
SHOWN = {"run_bootstrap", "run_train", "run_vision", "write_all", "write_report", "load_dataset",
         "featurize_dataset", "start"}   # start: LocalExecutor.start, the pool's fork (the serial start's end)


def events(folder: str | Path) -> list[dict]:
    out = []
    for p in glob.glob(str(Path(folder) / "t.*")):
        out += [json.loads(line) for line in Path(p).read_text().splitlines() if line.strip()]
    if not out:
        raise SystemExit(f"no trace files t.<pid> in {folder}")
    return sorted(out, key=lambda e: e["t"])


def timeline(ev: list[dict]) -> None:
    t0 = ev[0]["t"]
    order = list(dict.fromkeys(e["pid"] for e in ev))
    who = {p: "parent" if i == 0 else f"proc{i}" for i, p in enumerate(order)}
    stack: dict[int, list] = collections.defaultdict(list)
    for e in ev:
        w = who[e["pid"]]
        if e["ev"] == "begin":
            stack[e["pid"]].append(e)
        elif e["ev"] == "end":
            b = stack[e["pid"]].pop()
            fn = e["fn"].split(":")[1].split(".")[-1]
            if fn in SHOWN:
                print(f"  {w:7} {b['t'] - t0:7.1f} -> {e['t'] - t0:7.1f} s  wall {e['t'] - b['t']:6.1f}  "
                      f"cpu {e['cpu'] - b['cpu']:5.1f}  {fn} {e.get('task') or ''}")
        elif e["ev"] in ("start", "exit") or (e["ev"] == "imported" and e["mod"] == "gal_ppl.experiments.tasks"):
            what = "imported the task module" if e["ev"] == "imported" else e["ev"]
            print(f"  {w:7} {e['t'] - t0:7.1f} s  (cpu so far {e['cpu']:5.1f})  {what}")


def core_seconds(ev: list[dict]) -> tuple[dict[str, float], float, float]:
    """CPU seconds by phase over all processes, the total, and the wall span."""
    parent = ev[0]["pid"]
    stack: dict[int, list] = collections.defaultdict(list)
    fn: collections.Counter = collections.Counter()
    last: dict[int, float] = {}
    imported: dict[int, float] = {}
    for e in ev:
        last[e["pid"]] = max(last.get(e["pid"], 0.0), e["cpu"])
        mod = "gal_ppl.experiments.paper" if e["pid"] == parent else "gal_ppl.experiments.tasks"
        if e["ev"] == "imported" and e["mod"] == mod and e["pid"] not in imported:
            imported[e["pid"]] = e["cpu"]
        if e["ev"] == "begin":
            stack[e["pid"]].append(e)
        elif e["ev"] == "end":
            b = stack[e["pid"]].pop()
            if not any(x["fn"] == e["fn"] for x in stack[e["pid"]]):     # the outermost call of a kind
                fn[e["fn"].split(":")[1].split(".")[-1]] += e["cpu"] - b["cpu"]
    rows = {
        "imports (until the experiment's module is in)": sum(imported.values()),
        "loading the dataset and its cached features": fn["load_dataset"] + fn["featurize_dataset"],
        "supervised start (with its language-only evaluation)": fn["run_bootstrap"],
        "training: online EM passes (parse included)": fn["fit"] - fn["evaluate_ids"],
        "per-pass test evaluation (the learning curve)": fn["evaluate_ids"],
        "analyses, model load and save": (fn["classifier_accuracy"] + fn["constant_meanings"]
                                          + fn["figure5_table"] + fn["load"] + fn["save"]),
        "vision-only baseline": fn["run_vision"],
        "figures and report": fn["write_all"] + fn["write_report"],
    }
    total = sum(last.values())
    rows["the rest (pool, queues, results, exit)"] = total - sum(rows.values())
    return rows, total, ev[-1]["t"] - ev[0]["t"]


#: the phases during which a process keeps a core busy (tasks, the parent's figures)
BUSY = {"run_bootstrap", "run_train", "run_vision", "write_all"}


def idle_core(ev: list[dict]) -> tuple[float, float]:
    """``(span, idle)``: the wall seconds from the run's first task to its last event, and how
    much of it fewer than two of the run's processes were in a task or drawing (a core's worth
    idle on two cores: half the time one was, all of the time none was)."""
    stack: dict[int, list] = collections.defaultdict(list)
    busy = []
    for e in ev:
        if e["ev"] == "begin":
            stack[e["pid"]].append(e)
        elif e["ev"] == "end":
            b = stack[e["pid"]].pop()
            if e["fn"].split(":")[1].split(".")[-1] in BUSY:
                busy.append((b["t"], e["t"]))
    if not busy:
        return 0.0, 0.0
    first, end = min(a for a, _ in busy), ev[-1]["t"]
    cuts = sorted({first, end} | {a for a, _ in busy} | {b for _, b in busy})
    idle = 0.0
    for a, b in zip(cuts, cuts[1:]):
        k = sum(1 for s, t in busy if s <= (a + b) / 2 < t)
        idle += (b - a) * max(0, 2 - k) / 2
    return end - first, idle


def analyse(folders: list[str]) -> None:
    tables = []
    for d in folders:
        ev = events(d)
        exe = Path(d, "exe").read_text() if Path(d, "exe").exists() else "?"
        print(f"{d} ({exe}):")
        timeline(ev)
        tables.append(core_seconds(ev))
    print("\n| phase (core-s) | " + " | ".join(Path(d).name for d in folders) + " |")
    print("| --- |" + " --- |" * len(folders))
    for k in tables[0][0]:
        print(f"| {k} | " + " | ".join(f"{t[0][k]:.1f}" for t in tables) + " |")
    print("| **total core-s** | " + " | ".join(f"{t[1]:.1f}" for t in tables) + " |")
    print("| wall s | " + " | ".join(f"{t[2]:.1f}" for t in tables) + " |")
    spans = [idle_core(events(d)) for d in folders]
    print("| first task to exit, s (a core's worth idle) | "
          + " | ".join(f"{span:.1f} ({idle:.1f})" for span, idle in spans) + " |")


def main(args) -> None:
    if args.analyse:
        analyse(args.analyse)
        return
    from protocol_demo import compile_package  # as an installed package is: no source compiled per run

    compile_package(args.python, os.environ.get("PYTHONPATH"))
    with tempfile.TemporaryDirectory() as tmp:
        Path(tmp, "sitecustomize.py").write_text(TRACER)
        trace = Path(tmp) / "trace"
        trace.mkdir()
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([tmp] + [p for p in [os.environ.get("PYTHONPATH")] if p]),
                   GAL_TRACE=str(trace / "t"))
        env.pop("GAL_TRACE_DIR", None)
        if args.demo:   # gal demo as it is (its toys benchmark from GAL_DATA_HOME: --home)
            cmd = [args.python, "-m", "gal_ppl", "demo", "--out", str(Path(tmp) / "out"), "--quiet"]
            if args.home:
                env["GAL_DATA_HOME"] = args.home
        else:
            cmd = [args.python, "-m", "gal_ppl", "experiment", "paper", "--runs", str(args.runs), "--passes",
                   str(args.passes), "--jobs", str(args.jobs), "--out", str(Path(tmp) / "out"), "--quiet"]
            for part in args.skip:
                cmd += ["--skip", part]
            if args.data:
                cmd += ["--data", args.data]
            if args.batch_size is not None:
                cmd += ["--batch-size", str(args.batch_size)]
        subprocess.run(cmd, cwd="/", check=True, stdout=subprocess.DEVNULL, env=env)
        Path(trace, "exe").write_text(args.python)
        analyse([str(trace)])


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    add_data(ap)
    add_protocol(ap)
    ap.add_argument("--python", default=sys.executable, help="the installation's Python (default: this one)")
    ap.add_argument("--batch-size", type=int, default=None)
    ap.add_argument("--skip", nargs="*", default=["figure6", "synonyms"])
    ap.add_argument("--analyse", nargs="+", metavar="DIR", help="read traces written before instead of running")
    ap.add_argument("--demo", action="store_true", help="trace `gal demo` (its own settings) instead of the protocol")
    ap.add_argument("--home", default=None, help="with --demo: GAL_DATA_HOME, the folder of its toys benchmark")
    main(ap.parse_args())
