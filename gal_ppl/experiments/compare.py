"""Inference strategies side by side on one object-selection problem.

For a :class:`~gal_ppl.grounding.GroundingProblem` with its pointed-at set ``G``, every
strategy (named by a spec that :func:`gal_ppl.inference.get_strategy` reads, e.g. ``"exact"``,
``"enum"``, ``"mcsat:num_samples=300"``) is asked for its posterior (the E-step of the paper's
online EM, Section 4.2) and timed:

- ``P(G | x, O)``, the likelihood of eq. (1), ``Σ_z Σ_w P(z|x) P(w|O) P(G|z,w)``;
- the marginals ``P(z_i | x, O, G)`` over the beam and ``P(w[o,c] = 1 | x, O, G)``;
- their errors against a reference strategy (``exact`` by default): the largest and the mean
  absolute difference over the ``z`` and the ``w`` marginals;
- the effective sample size and R-hat when the strategy's ``Posterior.diagnostics`` carries
  them (MC-SAT: ``ess_min``, ``rhat_max``).

:func:`error_vs_samples` reruns a sampler with increasing ``num_samples`` and records its error
against the reference, the convergence curve that the ``gal serve`` page plots.

Example::

    from gal_ppl.experiments.compare import compare_strategies
    problem = model.problem("the red ones", scene, target=["s0", "s2"])
    for r in compare_strategies(problem, ["exact", "enum", "mcsat:num_samples=300"]):
        print(r.spec, r.seconds, r.prob, r.error_max)
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import torch

from gal_ppl.errors import GalError
from gal_ppl.inference import InferenceError, UnsupportedProblem, get_strategy

__all__ = ["StrategyResult", "compare_strategies", "error_vs_samples", "method_lines", "plan_summary",
           "posterior_errors", "status_of", "top_marginals"]


@dataclass
class StrategyResult:
    """One strategy's answer on one problem (``error`` set, and the rest empty, when it failed).

    ``z``: (N,) ``P(z_i | x, O, G)``; ``w``: (|O|, K) ``P(w[o,c] = 1 | x, O, G)`` as nested lists
    (columns in ``classifiers`` order). ``*_error_max`` / ``*_error_mean``: largest / mean
    absolute difference from the reference's marginals (``error_*`` over ``z`` and ``w``
    together); None for the reference itself or when either side failed.
    """

    spec: str
    name: str
    seconds: float = float("nan")
    log_likelihood: float = float("nan")
    prob: float = float("nan")
    z: list[float] = field(default_factory=list)
    w: list[list[float]] = field(default_factory=list)
    z_error_max: float | None = None
    z_error_mean: float | None = None
    w_error_max: float | None = None
    w_error_mean: float | None = None
    error_max: float | None = None
    error_mean: float | None = None
    ess: float | None = None
    rhat: float | None = None
    reference: bool = False
    error: str | None = None
    diagnostics: dict[str, Any] = field(default_factory=dict)
    method: str | None = None          # the method as the planner names it (conditioning, lifted, ...)
    status: str | None = None          # exact / bounded (...) / converged / NOT converged: ... / refused
    cost: float | None = None          # the exact planner's cost (tensor elements, costliest form)
    max_cost: float | None = None      # the cost it refuses above
    log_bound: float | None = None     # certified log(upper/lower) (0: exact)
    log_likelihood_se: float | None = None   # an estimate's standard error of log P(G)
    refused: bool = False              # error is the strategy's refusal (UnsupportedProblem)
    plans: list[dict[str, Any]] = field(default_factory=list)   # the exact planner's per-form plans

    def to_json(self) -> dict[str, Any]:
        """A JSON-safe dict (non-finite floats become None)."""
        return _json_safe(asdict(self))


def _json_safe(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, torch.Tensor):
        return _json_safe(x.detach().cpu().tolist())
    if hasattr(x, "tolist") and not isinstance(x, (str, bytes)):  # numpy arrays and scalars
        return _json_safe(x.tolist())
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, (bool, int, str)) or x is None:
        return x
    return str(x)


def _scalar(d: dict[str, Any], *keys: str) -> float | None:
    for k in keys:
        v = d.get(k)
        if isinstance(v, (int, float)) and not isinstance(v, bool):
            return float(v)
    return None


def posterior_errors(z: torch.Tensor, w: torch.Tensor, z_ref: torch.Tensor, w_ref: torch.Tensor
                     ) -> dict[str, float]:
    """Max and mean absolute differences of the ``z`` and ``w`` marginals from the reference's."""
    dz = (z.detach().double() - z_ref.detach().double()).abs().reshape(-1)
    dw = (w.detach().double() - w_ref.detach().double()).abs().reshape(-1)
    both = torch.cat([dz, dw])

    def mx(t):
        return float(t.max()) if t.numel() else 0.0

    def mean(t):
        return float(t.mean()) if t.numel() else 0.0

    return {"z_error_max": mx(dz), "z_error_mean": mean(dz), "w_error_max": mx(dw),
            "w_error_mean": mean(dw), "error_max": mx(both), "error_mean": mean(both)}


def plan_summary(forms: list[dict[str, Any]]) -> str:
    """``"lifted x2 (cost 1.2e+03), conditioning (cost 4.1e+05, bound 0)"``: the methods of the
    beam's forms (``Posterior.diagnostics['forms']`` of ``exact``) with their largest cost and
    ``log(upper/lower)`` bound."""
    by: dict[str, list[dict[str, Any]]] = {}
    for f in forms:
        by.setdefault(str(f.get("method")), []).append(f)
    parts = []
    for method, fs in sorted(by.items()):
        cost = max(math.inf if f.get("cost") is None else float(f["cost"]) for f in fs)   # None: inf in JSON
        bound = max(float(f.get("log_bound") or 0.0) for f in fs)
        n = f" x{len(fs)}" if len(fs) > 1 else ""
        parts.append(f"{method}{n} (cost {cost:.2g}" + (f", log(upper/lower) {bound:.2g})" if bound else ")"))
    return ", ".join(parts)


def status_of(row: dict[str, Any]) -> str:
    """``"exact"``, ``"bounded (log(upper/lower) ...)"``, ``"converged (...)"``, ``"NOT converged:
    ..."``, ``"refused"`` or ``"failed"`` for a :meth:`StrategyResult.to_json` row."""
    if row.get("error"):
        return "refused" if row.get("refused") else "failed"
    d = row.get("diagnostics") or {}
    if "converged" not in d and (str(d.get("strategy", row.get("name", ""))).startswith("exact")
                                 or "log_bound" in d or row.get("plans")):
        bound = float(d.get("log_bound") or 0.0)
        return "exact" if bound == 0.0 else f"bounded (log(upper/lower) {bound:.2g})"
    if d.get("converged"):
        return "converged (estimate; every marginal promised within 0.05 and 4 s.e.)"
    if "converged" not in d:
        return "exact" if d.get("method") else "answered"
    why = d.get("not_converged_reason") or d.get("auto_warning") or ""
    return "NOT converged" + (f": {why}" if why else "")


def _method_of(strategy, diag: dict[str, Any]) -> str:
    """The method's name: the exact planner's (``conditioning``, ``lifted``, ``lifted-rows``, ...,
    joined with ``+`` over forms), or MC-SAT's (the lifted sum inside it, or its proposal)."""
    if diag.get("method") == "mcsat" or "proposal" in diag:
        lifted, sampled = int(diag.get("lifted_forms") or 0), int(diag.get("sampled_forms") or 0)
        used = sorted({str(e) for e in diag.get("evidence_proposal") or []
                       if e is not None and e != "lifted (exact)"}) or [str(diag.get("proposal"))]
        parts = (["lifted sum"] if lifted else []) + (
            [f"importance sampling ({', '.join(used)})"] if sampled or not lifted else [])
        return "mcsat: " + " + ".join(parts)
    return str(diag.get("method") or getattr(strategy, "name", type(strategy).__name__))


def _refusal(strategy, problem, row: StrategyResult) -> None:
    """What a refused exact strategy would have done: its per-form plans, method and cost."""
    row.refused = True
    row.max_cost = _scalar(vars(strategy), "max_cost")
    try:
        plans = [p.as_dict() for p in strategy.form_plans(problem)]
    except (AttributeError, InferenceError, ValueError, NotImplementedError):
        return
    row.plans = plans
    row.method = "+".join(sorted({str(p["method"]) for p in plans}))
    row.cost = max((float(p["cost"]) for p in plans), default=None)


def _run(spec: str | Any, problem) -> tuple[StrategyResult, Any]:
    label = spec if isinstance(spec, str) else type(spec).__name__
    try:
        strategy = get_strategy(spec)
    except GalError as exc:
        return StrategyResult(spec=label, name=label, error=str(exc), status="failed"), None
    name = getattr(strategy, "name", type(strategy).__name__)
    t0 = time.perf_counter()
    try:
        with torch.no_grad():
            post = strategy.posterior(problem)
    except (InferenceError, ValueError) as exc:
        row = StrategyResult(spec=label, name=name, error=f"{type(exc).__name__}: {exc}")
        if isinstance(exc, UnsupportedProblem):
            _refusal(strategy, problem, row)
        row.status = status_of(asdict(row))
        return row, None
    seconds = time.perf_counter() - t0
    ll = float(torch.as_tensor(post.log_likelihood).detach())
    diag = dict(post.diagnostics or {})
    plans = [dict(f) for f in diag["forms"]] if isinstance(diag.get("forms"), list) else []
    if plans:      # the exact planner's per-form plans, in one line
        diag["plan"] = plan_summary(plans)
    res = StrategyResult(spec=label, name=name, seconds=seconds, log_likelihood=ll,
                         prob=math.exp(ll) if math.isfinite(ll) else 0.0,
                         z=post.z.detach().double().tolist(), w=post.w.detach().double().tolist(),
                         ess=_scalar(diag, "ess_min", "ess"), rhat=_scalar(diag, "rhat_max", "rhat"),
                         diagnostics={k: v for k, v in diag.items()
                                      if isinstance(v, (bool, int, float, str)) or v is None},
                         method=_method_of(strategy, diag), cost=_scalar(diag, "cost"),
                         max_cost=_scalar(vars(strategy), "max_cost"), log_bound=_scalar(diag, "log_bound"),
                         log_likelihood_se=_scalar(diag, "log_likelihood_se"), plans=_json_safe(plans))
    res.status = status_of(asdict(res))
    return res, post


def top_marginals(row: dict[str, Any], object_ids, classifiers, k: int = 3) -> list[list[Any]]:
    """The ``k`` largest ``P(w[o, c] = 1 | G)`` of a row: ``[object, classifier, probability]``."""
    cells = [(o, c, float(p)) for o, ws in zip(object_ids, row.get("w") or [], strict=False)
             for c, p in zip(classifiers, ws, strict=True)]
    return [list(t) for t in sorted(cells, key=lambda t: -t[2])[:k]]


def method_lines(rows: list[dict[str, Any]], object_ids, classifiers, k: int = 3) -> list[str]:
    """A text table, one row per strategy (:meth:`StrategyResult.to_json` rows of one problem):
    the method, its status, time, ``log P(G)`` (with its s.e. for an estimate), the planner's
    cost and bound, the error against the reference and the ``k`` largest marginals; a refusal
    is a row too, followed by its reason (``refused: ...``)."""
    def f(v, fmt):
        return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else fmt.format(v)

    out = [f"{'strategy':24s} {'method':40s} {'status':12s} {'seconds':>8s} {'log P(G)':>10s} {'s.e.':>7s} "
           f"{'cost':>8s} {'bound':>7s} {'err max':>8s}  top marginals"]
    for r in rows:
        status = str(r.get("status") or status_of(r))
        short = status.split(" (", 1)[0].split(":", 1)[0]
        se = r.get("log_likelihood_se")
        ll = None if r.get("error") else r.get("log_likelihood")
        top = "" if r.get("error") else ", ".join(f"{o} {c} {p:.3f}" for o, c, p in
                                                    top_marginals(r, object_ids, classifiers, k))
        err = "ref" if r.get("reference") else f(r.get("error_max"), "{:8.4f}")
        out.append(f"{str(r['spec'])[:24]:24s} {str(r.get('method') or '-')[:40]:40s} {short[:12]:12s} "
                   f"{f(r.get('seconds'), '{:8.3f}'):>8s} {f(ll, '{:10.4f}'):>10s} "
                   f"{f(se if not r.get('error') else None, '{:7.2g}'):>7s} {f(r.get('cost'), '{:8.2g}'):>8s} "
                   f"{f(r.get('log_bound'), '{:7.2g}'):>7s} {err:>8s}  {top}")
        if r.get("error"):
            out.append(f"    {'refused' if r.get('refused') else 'failed'}: {r['error'][:300]}")
        elif short.startswith("NOT"):
            out.append(f"    {status[:300]}")
    return out


def compare_strategies(problem, specs: Sequence[str | Any], reference: str | Any | None = "exact"
                       ) -> list[StrategyResult]:
    """Run every strategy of ``specs`` on ``problem`` (which needs its target ``G``) and
    compare its posterior with the ``reference`` strategy's (see the module docstring).

    The reference runs once, also when it is one of ``specs`` (its row has ``reference=True``
    and no errors). A strategy that fails (e.g. ``exact`` on a form that couples objects)
    gives a row with ``error`` set; a failing reference leaves every error field None.
    Results come in the order of ``specs``.
    """
    if getattr(problem, "target", None) is None:
        raise GalError("comparing strategies needs the pointed-at set G (the problem has no target)")
    if not specs:
        raise GalError("no strategies to compare")
    ref_post = None
    ref_row = None
    if reference is not None:
        ref_row, ref_post = _run(reference, problem)
        ref_row.reference = True
    out = []
    for spec in specs:
        if ref_row is not None and isinstance(spec, str) and spec == ref_row.spec:
            out.append(ref_row)
            continue
        row, post = _run(spec, problem)
        if (post is not None and ref_post is not None and row.error is None
                and math.isfinite(row.log_likelihood) and math.isfinite(ref_row.log_likelihood)):
            for k, v in posterior_errors(post.z, post.w, ref_post.z, ref_post.w).items():
                setattr(row, k, v)
        out.append(row)
    return out


def error_vs_samples(problem, sample_counts: Sequence[int], base: str = "mcsat",
                     reference: str | Any = "exact", **options: Any) -> list[dict[str, Any]]:
    """A sampler's error against the reference as ``num_samples`` grows.

    Runs ``get_strategy(base, num_samples=n, **options)`` for each ``n`` of ``sample_counts``
    and returns one dict per ``n``: ``num_samples``, ``seconds``, ``error_max``, ``error_mean``
    (and the ``z``/``w`` parts), ``ess``, ``rhat``; ``error`` holds a message instead when a run
    failed. The reference runs once.
    """

    counts = [int(n) for n in sample_counts]
    if not counts or any(n < 1 for n in counts):
        raise GalError(f"sample counts must be positive integers, got {list(sample_counts)}")
    if getattr(problem, "target", None) is None:
        raise GalError("comparing strategies needs the pointed-at set G (the problem has no target)")
    ref_row, ref_post = _run(reference, problem)
    if ref_post is None:
        raise GalError(f"the reference strategy failed: {ref_row.error}")
    rows = []
    for n in counts:
        try:
            strategy = get_strategy(base, num_samples=n, **options)
        except GalError as exc:
            raise GalError(f"bad sampler {base!r}: {exc}") from exc
        row, post = _run(strategy, problem)
        d: dict[str, Any] = {"num_samples": n, "seconds": row.seconds, "ess": row.ess, "rhat": row.rhat,
                             "error": row.error}
        if post is not None:
            d.update(posterior_errors(post.z, post.w, ref_post.z, ref_post.w))
        rows.append(_json_safe(d))
    return rows
