"""gal compare: inference strategies side by side on the same object-selection problems."""

from __future__ import annotations

import io
import math

from gal_ppl.commands._common import (
    add_data_selection,
    check_data_folder,
    load_data,
    nonneg_int,
    optional_out,
    positive_int,
    set_threads,
)
from gal_ppl.errors import GalError

HELP = "inference strategies side by side: time, log P(G), marginal errors, ESS, R-hat"
DESCRIPTION = (
    "Run several inference strategies on the same problems and compare them with a reference "
    "(exact by default; where exact is infeasible, a long MC-SAT run, and the table says so). "
    "Problems come from a dataset (MODEL DATA: every example with its pointing G) or from a "
    "generated family (--family exists|relation|mixed|unary --objects N). --panel: the strategy "
    "panel of gal serve, both exact methods beside MC-SAT on a relational scene (--objects, "
    "default 20, --pointed, --seed), one table row per method: its answer, time, cost and bound, "
    "or why it refused.")

_LONG_MCSAT = "mcsat:proposal=prior,likelihood_samples=50000,seed=12345"


def add_arguments(p):
    p.add_argument("model", metavar="MODEL", nargs="?", help="a model folder (with DATA)")
    p.add_argument("data", metavar="DATA", nargs="?", help="a dataset folder (with MODEL)")
    p.add_argument("--inference", nargs="+", default=None, metavar="SPEC",
                   help="strategies to compare, e.g. exact enum \"mcsat:num_samples=300\" (default: exact "
                        "and mcsat:num_samples=300; with --panel: exact by conditioning and lifted, mcsat, "
                        "mcsat:lifted=false)")
    p.add_argument("--reference", default="exact", metavar="SPEC",
                   help="the strategy errors are measured against (default exact; falls back to "
                        "a long MC-SAT run per problem where exact refuses)")
    p.add_argument("--family", choices=["unary", "exists", "relation", "mixed"],
                   help="generated problems instead of a dataset")
    p.add_argument("--objects", type=positive_int, default=None,
                   help="objects per generated problem (default 10; 20 with --panel)")
    p.add_argument("--panel", action="store_true",
                   help="the strategy panel's relational scene: λx.∃y.left_of(x,y) ∧ color(y,red), "
                        "G = the first --pointed objects")
    p.add_argument("--pointed", type=positive_int, default=2, help="|G| of the --panel scene (default 2)")
    p.add_argument("--problems", type=positive_int, default=5,
                   help="how many problems (generated ones, or the first examples of DATA)")
    p.add_argument("--seed", type=nonneg_int, default=0, help="seed of the first generated problem")
    p.add_argument("--json", action="store_true", help="print every row as JSON")
    p.add_argument("--plot", metavar="FILE.png", help="plot error against time per strategy")
    p.add_argument("--force", action="store_true", help="replace --plot even if gal-ppl did not write it")
    add_data_selection(p)


def _problems(args):
    if args.family:
        from gal_ppl.grounding.families import generate_problem  # noqa: PLC0415  off gal --help's path

        return [(f"{args.family}-{args.objects}-s{args.seed + k}",
                 generate_problem(args.family, args.objects, seed=args.seed + k))
                for k in range(args.problems)]
    if not (args.model and args.data):
        raise GalError("give MODEL and DATA, or --family (with --objects)")
    from gal_ppl.joint import JointModel  # noqa: PLC0415  off gal --help's path

    check_data_folder(args.data)
    model = JointModel.load(args.model)
    ds = load_data(args, extractor=args.extractor or model.extractor, progress=False)
    out = []
    for ex in ds.examples:
        if len(out) >= args.problems:
            break
        p = model.problem(ex.sentence, ds.scene(ex.scene), target=ex.target)
        if p is not None:
            out.append((ex.id, p))
    if not out:
        raise GalError(f"no example of {args.data} gives a grounding problem")
    return out


def compare_all(problems, specs, reference="exact", keep_w=False):
    """Rows (dicts) of :func:`gal_ppl.experiments.compare.compare_strategies` for every problem,
    with ``problem`` and ``reference_used`` added (the ``z``/``w`` marginals only with
    ``keep_w``); where ``reference`` fails, a long MC-SAT run
    is the reference (``reference_used`` says which)."""
    from gal_ppl.experiments.compare import compare_strategies  # noqa: PLC0415  off gal --help's path

    rows = []
    for pid, problem in problems:
        res = compare_strategies(problem, specs, reference=reference)
        used = reference
        ref_failed = reference is not None and not any(r.reference and r.error is None for r in res) \
            and all(r.error_max is None for r in res)
        if ref_failed:
            used = _LONG_MCSAT
            res = compare_strategies(problem, specs, reference=used)
        for r in res:
            d = r.to_json()
            if not keep_w:
                d.pop("z", None)
                d.pop("w", None)
            d.update(problem=pid, reference_used=used, objects=problem.num_objects)
            rows.append(d)
    return rows


def summarise(rows, specs):
    """Per strategy: mean seconds, mean log P(G), max / mean error, min ESS, max R-hat, failures."""

    out = []
    for spec in specs:
        mine = [r for r in rows if r["spec"] == spec]
        ok = [r for r in mine if r.get("error") is None]

        def vals(k, ok=ok):
            return [r[k] for r in ok if isinstance(r.get(k), (int, float))]

        def agg(f, k):
            v = vals(k)
            return f(v) if v else None

        out.append({"spec": spec, "problems": len(mine), "failed": len(mine) - len(ok),
                    "seconds": agg(lambda v: sum(v) / len(v), "seconds"),
                    "log_likelihood": agg(lambda v: sum(v) / len(v), "log_likelihood"),
                    "error_max": agg(max, "error_max"),
                    "error_mean": agg(lambda v: sum(v) / len(v), "error_mean"),
                    "ess_min": agg(min, "ess"),
                    "rhat_max": agg(lambda v: max((x for x in v if math.isfinite(x)), default=None), "rhat"),
                    "not_converged": sum(1 for r in ok if (r.get("diagnostics") or {}).get("converged") is False),
                    "failures": sorted({r["error"] for r in mine if r.get("error")})[:3],
                    "plans": sorted({r["diagnostics"]["plan"] for r in ok
                                     if isinstance(r.get("diagnostics"), dict) and r["diagnostics"].get("plan")})[:3]})
    return out


def _fmt(v, f="{:.3g}"):
    return "-" if v is None else f.format(v)


def _plot(rows, specs, path):
    import matplotlib  # noqa: PLC0415  off gal --help's path

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415  off gal --help's path

    from gal_ppl.data.files import atomic_write_bytes  # noqa: PLC0415  off gal --help's path

    fig, ax = plt.subplots(figsize=(6, 4))
    plotted = 0
    for spec in specs:
        pts = [(r["seconds"], r["error_max"]) for r in rows
               if r["spec"] == spec and r.get("error_max") is not None and r.get("seconds")]
        if pts:
            ax.scatter(*zip(*pts, strict=True), label=spec, s=18)
            plotted += 1
    ax.set_xscale("log")
    ax.set_xlabel("seconds per problem")
    ax.set_ylabel("max |marginal error| vs reference")
    if plotted:
        ax.legend(fontsize=8)
    else:  # every method was refused or had no reference: say so on the figure, not by a blank legend
        ax.text(0.5, 0.5, "no method has an error against the reference", ha="center", va="center",
                transform=ax.transAxes, fontsize=9)
    fig.tight_layout()

    buf = io.BytesIO()
    from gal_ppl.data.outputs import PNG_SOFTWARE  # noqa: PLC0415  off gal --help's path

    fig.savefig(buf, format="png", dpi=110, metadata={"Software": PNG_SOFTWARE})  # ours: -o may replace it
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def run(args) -> int:
    set_threads()
    if args.panel:
        return _panel(args)
    if args.objects is None:
        args.objects = 10
    specs = list(args.inference or ["exact", "mcsat:num_samples=300"])
    inputs = [getattr(args, "model", None), getattr(args, "data", None)]
    # the picture's path is checked (and locked) before the strategies run
    with optional_out(args.plot, "picture", args, inputs=inputs):
        return _run(args, specs)


def _panel(args) -> int:
    """``--panel``: gal serve's strategy panel as a table (one row per method)."""
    from gal_ppl.data.files import dumps_json  # noqa: PLC0415  off gal --help's path
    from gal_ppl.experiments.compare import method_lines  # noqa: PLC0415  off gal --help's path
    from gal_ppl.serve.strategy_panel import PANEL_SPECS, panel_problem, strategy_panel  # noqa: PLC0415  torch

    if args.family or args.model or args.data or args.plot:
        raise GalError("--panel makes its own scene: give no MODEL DATA, --family or --plot with it")
    m = 20 if args.objects is None else args.objects
    if args.pointed > m:
        raise GalError(f"--pointed {args.pointed} is more than the scene's {m} objects")
    specs = list(args.inference or PANEL_SPECS)
    out = strategy_panel(m, args.pointed, args.seed, specs=specs, full=True)
    if args.json:
        print(dumps_json({"format": "gal-ppl-compare-panel", **out}, indent=1))
        return 0
    p = panel_problem(m, args.pointed, args.seed)
    print(f"{out['form']} over {m} objects, G = {{{', '.join(out['pointed'])}}} (seed {args.seed}); "
          f"errors against {out['reference']}")
    for line in method_lines(out["rows"], p.object_ids, p.classifiers):
        print(line)
    return 0


def _run(args, specs) -> int:
    from gal_ppl.data.files import dumps_json  # noqa: PLC0415  off gal --help's path

    problems = _problems(args)
    rows = compare_all(problems, specs, reference=args.reference, keep_w=len(problems) == 1)
    summary = summarise(rows, specs)
    if args.plot:
        _plot(rows, specs, args.plot)
    if args.json:
        print(dumps_json({"format": "gal-ppl-compare", "reference": args.reference,
                          "summary": summary, "rows": rows}, indent=1))
        return 0
    refs = sorted({r["reference_used"] for r in rows})
    print(f"{len({r['problem'] for r in rows})} problems; errors against: {', '.join(refs)}")
    print(f"{'strategy':34s} {'seconds':>9s} {'log P(G)':>9s} {'err max':>8s} {'err mean':>8s} "
          f"{'ESS min':>8s} {'R-hat':>6s} failed")
    for s in summary:
        print(f"{s['spec'][:34]:34s} {_fmt(s['seconds'], '{:9.4f}'):>9s} "
              f"{_fmt(s['log_likelihood'], '{:9.3f}'):>9s} {_fmt(s['error_max'], '{:8.4f}'):>8s} "
              f"{_fmt(s['error_mean'], '{:8.4f}'):>8s} {_fmt(s['ess_min'], '{:8.0f}'):>8s} "
              f"{_fmt(s['rhat_max'], '{:6.2f}'):>6s} {s['failed']}")
        if s.get("not_converged"):
            print(f"    NOT CONVERGED on {s['not_converged']} of {s['problems'] - s['failed']} problems "
                  f"(estimates, not answers: see docs/mcsat.md)")
        for pl in s.get("plans", []):
            print(f"    plan: {pl[:150]}")
        for f in s["failures"]:
            print(f"    failed: {f[:150]}")
    if len(problems) == 1:       # one problem: a row per method, as the panel shows it
        from gal_ppl.experiments.compare import method_lines  # noqa: PLC0415  off gal --help's path

        pid, prob = problems[0]
        print(f"\n{pid}, {prob.num_objects} objects, |G| = {int(prob.target.sum())}:")
        for line in method_lines(rows, prob.object_ids, prob.classifiers):
            print(line)
    if args.plot:
        print(f"plot: {args.plot}")
    return 0
