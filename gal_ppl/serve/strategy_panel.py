"""The strategy panel of ``gal serve`` (issue 22, item 6): exact inference by both methods beside
MC-SAT on a relational scene, so that a student sees where each method is exact and what it costs.

The scene is synthetic and seeded: :func:`gal_ppl.grounding.families.generate_problem`
(``"custom"``) with the one relational form ``λx.∃y.left_of(x,y) ∧ color(y,red)`` ("the object
left of a red one") over ``num_objects`` objects, the pointed-at set ``G`` the first ``pointed``
objects. Each strategy of ``specs`` (default ``exact:method=condition``, ``exact:method=lifted``,
``mcsat``) answers ``P(w | x, O, G)`` (Matuszek et al. 2012, eq. 1, with ``G`` observed); its row
says how long it took, whether its answer is exact, bounded (certified ``log(upper/lower)``) or
a converged / unconverged estimate, the plan (``exact``'s per-form plan, or MC-SAT's proposal),
the answer (``log P(G)``, the most probable ``red`` witnesses) and its largest error against the
reference (``exact:method=lifted``, or the first exact strategy that answered). A refusal
(conditioning on 2^20 rows at 20 objects) is a row with its reason and cost, not an error of the
request.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch

from gal_ppl.experiments.compare import compare_strategies, plan_summary
from gal_ppl.grounding import GroundingProblem
from gal_ppl.grounding.families import generate_problem

__all__ = ["PANEL_FORM", "PANEL_SPECS", "panel_problem", "strategy_panel"]

PANEL_FORM = "λx.∃y.left_of(x,y) ∧ color(y,red)"
PANEL_SPECS = ("exact:method=condition", "exact:method=lifted", "mcsat", "mcsat:lifted=false")
#: how many of the most probable witnesses a row lists
TOP = 5


def panel_problem(num_objects: int = 20, pointed: int = 2, seed: int = 0):
    """The panel's scene as a :class:`~gal_ppl.grounding.GroundingProblem` with ``G`` = the
    first ``pointed`` objects (module docstring)."""
    p = generate_problem("custom", num_objects, seed=seed, forms=[PANEL_FORM])
    target = torch.arange(num_objects) < pointed
    return GroundingProblem(p.logical_forms, p.log_prior, p.classifiers, p.logits, p.object_ids, target,
                            relations=p.relations, relation_logits=p.relation_logits)


def _plan(row: dict[str, Any]) -> str:
    d = row.get("diagnostics") or {}
    if d.get("plan"):
        return str(d["plan"])
    if row.get("plans"):     # a refusal: what the planner would have done
        return plan_summary(row["plans"])
    if d.get("method") == "mcsat" or "proposal" in d:
        lifted, sampled = int(d.get("lifted_forms") or 0), int(d.get("sampled_forms") or 0)
        parts = []
        if lifted:
            parts.append(f"{lifted} form(s) exact by the lifted sum inside MC-SAT")
        if sampled or not lifted:
            parts.append(f"{sampled} form(s) P(G|z) by importance sampling (proposal {d.get('proposal')}, "
                         f"{d.get('likelihood_samples')} samples per form)")
        return "MC-SAT: " + "; ".join(parts)
    return str(d.get("method") or row.get("name") or "")


def strategy_panel(num_objects: int = 20, pointed: int = 2, seed: int = 0,
                   specs: Sequence[str] = PANEL_SPECS, full: bool = False) -> dict[str, Any]:
    """Every strategy of ``specs`` on :func:`panel_problem`, one JSON-safe row each (module
    docstring): ``spec``, ``method`` (as the planner names it: ``conditioning``, ``lifted``,
    ``lifted-rows``, ...; or MC-SAT's), ``seconds``, ``status``, ``plan``, ``log_likelihood`` and
    its ``log_likelihood_se`` (an estimate's), the planner's ``cost``, ``max_cost`` and
    ``log_bound``, its ``rules``, ``top_witnesses`` (``[object, P(red)]``, most probable first),
    ``error_max`` against the reference, ``refused`` and ``error`` (the refusal, with the cost
    and plan filled in from the planner) and the scalar diagnostics. ``full``: also ``rows``,
    :func:`~gal_ppl.experiments.compare.compare_strategies`' own rows."""
    problem = panel_problem(num_objects, pointed, seed)
    exacts = [s for s in specs if s.split(":", 1)[0].strip().lower() == "exact"]
    reference = "exact:method=lifted" if "exact:method=lifted" in specs or not exacts else exacts[0]
    results = [r.to_json() for r in compare_strategies(problem, list(specs), reference=reference)]
    col = list(problem.classifiers).index("red")
    ids = list(problem.object_ids)
    rows = []
    for r in results:
        top = []
        if not r.get("error") and r.get("w"):
            red = [(ids[i], float(w[col])) for i, w in enumerate(r["w"])]
            top = [[o, p] for o, p in sorted(red, key=lambda t: -t[1])[:TOP]]
        ll = r.get("log_likelihood")
        rows.append({"spec": r["spec"], "method": r.get("method"), "seconds": r.get("seconds"),
                     "status": r.get("status"), "plan": _plan(r),
                     "log_likelihood": ll if isinstance(ll, float) and math.isfinite(ll) else None,
                     "log_likelihood_se": r.get("log_likelihood_se"), "cost": r.get("cost"),
                     "max_cost": r.get("max_cost"), "log_bound": r.get("log_bound"),
                     "top_witnesses": top, "error_max": r.get("error_max"), "reference": r.get("reference"),
                     "refused": r.get("refused"), "error": r.get("error"),
                     "rules": [rule for f in r.get("plans") or [] for rule in f.get("rules") or []],
                     "diagnostics": r.get("diagnostics") or {}})
    out = {"form": PANEL_FORM, "num_objects": num_objects, "pointed": ids[:pointed], "seed": seed,
           "reference": reference, "results": rows}
    if full:        # also compare's own rows (the marginals included), for gal compare --panel
        out["rows"] = results
    return out
