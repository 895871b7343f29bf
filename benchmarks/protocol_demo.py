"""``gal demo``, side by side: a baseline installation against this checkout, alternating.

Runs ``gal demo --quiet`` (2 runs x 3 passes, Figure 6 at three sizes, one synonym run;
``--jobs 2``) with the baseline's Python (e.g. commit 6283193 installed non-editable into its
own venv) and with this checkout's, ``--repeat`` rounds, the order alternating, and prints
each run's wall time and CPU time (user + system of the command and its worker processes),
the Joint, Vision-only and Language-only F1 means, the command's serial ends (seconds from its
start to its first line, the imports, and from its last line to its exit), and the ratios of
the medians::

    .venv/bin/python benchmarks/protocol_demo.py --baseline-python /work/wt/baseline-6283193/.venv/bin/python \\
        --baseline-home BASE_HOME --home HOME [--repeat 2] [--before DIR]

``gal demo`` reads the toys benchmark from ``$GAL_DATA_HOME/toys``: give each installation its
own data home (``--baseline-home``, ``--home``), holding the same benchmark (a copy), so
that each finds its own feature cache (its key differs between versions; with one folder
every run would featurise afresh and overwrite the other's cache). Each run writes into a
fresh temporary folder, from ``/``.

Before the first round each installation's ``gal_ppl`` package is compiled to bytecode
(``python -m compileall``, which writes ``__pycache__`` even under ``PYTHONDONTWRITEBYTECODE``):
a ``pip install`` does that for a non-editable installation, while an editable checkout run
with ``PYTHONDONTWRITEBYTECODE=1`` would otherwise compile its ~140 modules from source in
every run (0.8 CPU s of the command's serial start), which is no part of what is compared.

Without ``--baseline-python`` it compares ``--before`` with this checkout alone (one data home,
``--home``), and also checks that the two give the same demo: ``results.json`` equal in every
run once its timings are left out (the keys ``timing`` and ``seconds``/``*_seconds``), and the
PNG figures the same bytes::

    .venv/bin/python benchmarks/protocol_demo.py --before DIR --home HOME --repeat 3
"""

from __future__ import annotations

import hashlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from _common import cli_parser, load
from protocol_speed import SYSTEMS, _child_cpu


def run(python: str, home: str | None, pythonpath: str | None = None) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ)
        if home:
            env["GAL_DATA_HOME"] = home
        if pythonpath:
            env["PYTHONPATH"] = pythonpath
        cmd = [python, "-m", "gal_ppl", "demo", "--quiet", "--out", str(Path(tmp) / "demo")]
        t, c = time.perf_counter(), _child_cpu()
        first = last = None
        with subprocess.Popen(cmd, cwd="/", stdout=subprocess.PIPE, env=env, text=True) as p:
            assert p.stdout is not None
            for _ in p.stdout:   # the first line comes after the imports; the last before the exit
                last = time.perf_counter()
                first = first or last
        if p.returncode:
            raise subprocess.CalledProcessError(p.returncode, cmd)
        end = time.perf_counter()
        wall, cpu = end - t, _child_cpu() - c
        res = json.loads((Path(tmp) / "demo" / "results.json").read_text())
        pngs = {f.name: hashlib.sha256(f.read_bytes()).hexdigest() for f in sorted((Path(tmp) / "demo").glob("*.png"))}
    f1 = {k: res["figure4"][k]["mean"]["f1"]["mean"] for k, _ in SYSTEMS}
    sd = res["figure4"]["joint"]["mean"]["f1"].get("std")
    return {"wall": wall, "cpu": cpu, "f1": f1, "joint_sd": sd,
            "head": (first or end) - t, "tail": end - (last or end), "results": untimed(res), "pngs": pngs}


def untimed(doc):
    """``doc`` (a results.json) without its timings: the keys ``timing``, ``seconds`` and ``*_seconds``."""
    if isinstance(doc, dict):
        return {k: untimed(v) for k, v in doc.items()
                if k not in {"timing", "seconds"} and not k.endswith("_seconds")}
    if isinstance(doc, list):
        return [untimed(v) for v in doc]
    return doc


def compile_package(python: str, pythonpath: str | None) -> str:
    """Compile the ``gal_ppl`` that ``python`` imports (with ``pythonpath`` first) to bytecode;
    its folder."""
    env = dict(os.environ)
    if pythonpath:
        env["PYTHONPATH"] = pythonpath
    where = subprocess.run([python, "-c", "import gal_ppl, os; print(os.path.dirname(gal_ppl.__file__))"],
                           cwd="/", env=env, check=True, capture_output=True, text=True).stdout.strip()
    subprocess.run([python, "-m", "compileall", "-q", where], cwd="/", env=env, check=True,
                   stdout=subprocess.DEVNULL)
    return where


def main(args) -> None:
    if not args.baseline_python and not args.before:
        raise SystemExit("give --baseline-python, --before DIR, or both")
    configs = [("baseline", args.baseline_python, args.baseline_home, None)] if args.baseline_python else []
    if args.before:   # this checkout's Python, an older gal_ppl/ first on the path
        configs.append(("before", sys.executable, args.home, args.before))
    configs.append(("this tree", sys.executable, args.home, None))
    out: dict[str, list[dict]] = {name: [] for name, *_ in configs}
    for name, python, _, path in configs:
        print(f"{name}: bytecode of {compile_package(python, path)}", flush=True)
    for r in range(args.repeat):
        for name, python, home, path in (configs if r % 2 == 0 else configs[::-1]):
            res = run(python, home, path)
            out[name].append(res)
            f1 = " ".join(f"{label} {res['f1'][k]:.3f}" for k, label in SYSTEMS)
            print(f"round {r + 1} {name:>9}: {res['wall']:6.1f} s wall, {res['cpu']:6.1f} CPU s, F1 {f1} "
                  f"(Joint sd {res['joint_sd']}); start to first line {res['head']:.2f} s, last line to "
                  f"exit {res['tail']:.2f} s ({load()})", flush=True)
    med = {name: (statistics.median(x["wall"] for x in rs), statistics.median(x["cpu"] for x in rs))
           for name, rs in out.items()}
    bw, bc = med[configs[0][0]]
    for name, (w, c) in med.items():
        print(f"{name:>9}: median {w:6.1f} s wall ({bw / w:.2f}x), {c:6.1f} CPU s ({bc / c:.2f}x)")
    if args.before:
        runs = out["before"] + out["this tree"]
        same = all(r["results"] == runs[0]["results"] for r in runs)
        pngs = all(r["pngs"] == runs[0]["pngs"] for r in runs)
        print(f"before and this tree: results.json equal but for the timings in all {len(runs)} runs: "
              f"{'yes' if same else 'NO'}; PNGs the same bytes: {'yes' if pngs else 'NO'}")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    ap.add_argument("--baseline-python", default=None, metavar="PYTHON",
                    help="the baseline installation's Python (without it: --before against this checkout)")
    ap.add_argument("--baseline-home", default=None, help="GAL_DATA_HOME for the baseline")
    ap.add_argument("--home", default=None, help="GAL_DATA_HOME for this checkout")
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--before", default=None, metavar="DIR",
                    help="also run this checkout's Python with DIR first on PYTHONPATH (DIR/gal_ppl an older "
                         "commit's package, e.g. `git archive COMMIT gal_ppl | tar -x -C DIR` with the compiled "
                         "gal_ppl/ccg/_chart_core*.so copied in; models/ and inference/ stay this checkout's)")
    main(ap.parse_args())
