"""The joint model as a weighted CNF for MC-SAT, and a form's selection read off sampled worlds.

The joint model of Matuszek et al. (ICML 2012), eq. (1), ``P(z|x) P(w|O) P(G|z,w)``, is a
Markov logic network over boolean variables (docs/mcsat.md):

- ``z_i`` for each of the beam's N logical forms, with the hard clauses *exactly one*
  (``z_1 ∨ … ∨ z_N`` and ``¬z_i ∨ ¬z_j``) and a soft unit clause ``z_i`` of weight
  ``log P(z_i|x) − min_j log P(z_j|x) ≥ 0``. Under exactly-one the state with ``z_i`` true
  satisfies only that prior clause, so ``P(z_i) ∝ exp(log p_i − m) ∝ p_i``: the shift is a
  constant. A form with ``P(z_i|x) = 0`` gets the hard clause ``¬z_i``.
- ``w[o, c]`` for each object and each classifier of ``problem.classifiers``, with the soft unit
  clause ``w[o,c]`` of weight ``logit`` when the logit is positive, else ``¬w[o,c]`` of weight
  ``−logit``: ``P(w=1)/P(w=0) = e^{logit}``, the classifier's sigmoid.
- when ``G`` is known, for each form ``i`` the CNF of ``z_i(w) = G`` from
  :func:`gal_ppl.logic.selection_cnf`, every clause made conditional as ``¬z_i ∨ clause``, with
  the form's own Tseitin auxiliaries. The auxiliaries' definitions (equivalences, the clauses
  of two or more literals) are hard for every ``w``; only the per-object assertions "``o`` is
  (not) selected" (unit clauses) become ``¬z_i ∨ assertion``. Each ``(z, w)`` thus has exactly
  one auxiliary completion, the distribution over ``(z, w)`` is exactly ``P(z, w | x, O, G)``,
  and switching ``z`` costs only the assertions the current ``w`` violates. (A CNF not shaped
  this way gets every clause conditional and a clamp ``z_i ∨ ¬a`` per auxiliary: still exact,
  slower to mix.) The ``z`` variables form an exactly-one group for the sampler's swap moves.

:func:`problem_cnf` builds this CNF and its variable layout; :func:`form_selections` computes
``z(w_s)`` of a form for sampled worlds. :class:`~gal_ppl.inference.mcsat.strategy.MCSATStrategy`
samples the CNF.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from gal_ppl.grounding import GroundingProblem
from gal_ppl.inference.base import NotALogProbability, UnsupportedProblem, require_target
from gal_ppl.inference.mcsat.blockmove import parse_gates
from gal_ppl.inference.mcsat.samplesat import WeightedCNF
from gal_ppl.logic import LogicError, NotFactorizable, classifiers_of, evaluate, selection_cnf, unary_formula

__all__ = ["form_selections", "problem_cnf"]


def problem_cnf(problem: GroundingProblem, with_target: bool = True) -> tuple[WeightedCNF, dict]:
    """The weighted CNF of ``problem`` (see the module docstring) and its variable layout:
    ``layout["z"]`` (N,) and ``layout["w"]`` (|O|, K) 1-based variable numbers, and
    ``layout["consistent"]`` (N,) bool, False for forms that cannot select ``G`` at all, and
    ``layout["gates"]``: the Tseitin auxiliaries as :class:`~gal_ppl.inference.mcsat.blockmove.Gate`
    definitions (global variables), or None when they are not plain and/or equivalences."""
    n, m, k = len(problem.logical_forms), problem.num_objects, len(problem.classifiers)
    log_prior = problem.log_prior.detach().double().cpu().numpy()
    logits = problem.logits.detach().double().cpu().numpy()
    zvar = np.arange(1, n + 1)
    wvar = n + 1 + np.arange(m * k).reshape(m, k)
    hard: list[tuple[int, ...]] = [tuple(int(v) for v in zvar)]
    hard += [(-int(zvar[i]), -int(zvar[j])) for i in range(n) for j in range(i + 1, n)]
    finite = np.isfinite(log_prior)
    if np.isnan(log_prior).any() or np.isposinf(log_prior).any():
        raise NotALogProbability("the parse beam's log_prior has NaN or +inf entries (a NaN in the parser's weights)")
    soft: list[tuple[tuple[int, ...], float]] = []
    low = log_prior[finite].min() if finite.any() else 0.0
    for i in range(n):
        if finite[i]:
            soft.append(((int(zvar[i]),), float(log_prior[i] - low)))
        else:
            hard.append((-int(zvar[i]),))
    if np.isnan(logits).any():
        raise NotALogProbability("the classifiers' logits have NaN entries "
                                 "(a NaN in the scene's features or the classifiers' weights)")
    for o in range(m):
        for c in range(k):
            l, v = logits[o, c], int(wvar[o, c])
            if math.isinf(l):
                hard.append((v if l > 0 else -v,))
            else:
                soft.append(((v,), float(l)))
    consistent = np.array(finite, copy=True)
    num_vars = n + m * k
    nr = len(problem.relations)
    rvar = num_vars + 1 + np.arange(m * m * nr).reshape(m, m, nr)
    num_vars += m * m * nr
    if nr:   # relation atoms: soft unit clauses from their logits; r(o, o) is false
        rlog = problem.relation_logits.detach().double().cpu().numpy()
        if np.isnan(rlog).any():
            raise NotALogProbability("the relation logits have NaN entries "
                                     "(a NaN in the pair features or the relations' weights)")
        for a in range(m):
            for b in range(m):
                for j in range(nr):
                    l, v = rlog[a, b, j], int(rvar[a, b, j])
                    if a == b:
                        hard.append((-v,))
                    elif math.isinf(l):
                        hard.append((v if l > 0 else -v,))
                    else:
                        soft.append(((v,), float(l)))
    gates: list | None = []
    if with_target:
        target = require_target(problem).cpu().numpy()
        chosen = [oid for oid, t in zip(problem.object_ids, target) if t]
        cidx = problem.classifier_index()
        ridx = problem.relation_index()
        oidx = {o: i for i, o in enumerate(problem.object_ids)}
        for i, z in enumerate(problem.logical_forms):
            try:
                cnf = selection_cnf(z, problem.object_ids, chosen)
            except LogicError as exc:
                raise UnsupportedProblem(f"mcsat cannot ground logical form {i} ({z}): {exc}") from exc
            local: dict[int, int] = {}
            aux: list[int] = []
            for j, key in enumerate(cnf.variables, start=1):
                if isinstance(key, tuple) and len(key) == 2 and key[0] == "aux":
                    num_vars += 1
                    local[j] = num_vars
                    aux.append(num_vars)
                elif (isinstance(key, tuple) and len(key) == 2 and key[0] in cidx
                      and key[1] in oidx):
                    local[j] = int(wvar[oidx[key[1]], cidx[key[0]]])
                elif (isinstance(key, tuple) and len(key) == 3 and key[0] in ridx
                      and key[1] in oidx and key[2] in oidx):
                    local[j] = int(rvar[oidx[key[1]], oidx[key[2]], ridx[key[0]]])
                else:
                    raise UnsupportedProblem(
                        f"mcsat: logical form {i} ({z}) needs variable {key!r}, which has no "
                        f"classifier or relation logit in this problem (problem.classifiers, "
                        f"problem.relations)")
            is_aux = set(j for j, key in enumerate(cnf.variables, start=1)
                         if isinstance(key, tuple) and len(key) == 2 and key[0] == "aux")
            # Tseitin definitions (clauses of 2+ literals, each with an auxiliary) hold for every
            # w; only the per-object assertions (unit clauses) depend on z_i. If the CNF is
            # shaped otherwise, every clause is made conditional and the auxiliaries clamped.
            split = all(len(c) <= 1 or any(abs(l) in is_aux for l in c) for c in cnf.clauses)
            parsed = parse_gates(cnf.clauses, {j: cnf.variables[j - 1][1] for j in is_aux},
                                 local) if split else None
            gates = None if gates is None or parsed is None else gates + parsed
            for clause in cnf.clauses:
                if not clause:
                    consistent[i] = False
                lits = tuple((1 if l > 0 else -1) * local[abs(l)] for l in clause)
                hard.append(lits if split and len(lits) >= 2 else (-int(zvar[i]),) + lits)
            if not split:
                hard += [(int(zvar[i]), -a) for a in aux]   # aux off while z_i is off
    layout = {"z": zvar, "w": wvar, "r": rvar, "consistent": consistent,
              "gates": gates if with_target else None}
    return WeightedCNF.build(num_vars, hard, soft, [tuple(int(v) for v in zvar)]), layout


def form_selections(form: Any, worlds: np.ndarray, problem: GroundingProblem,
                    rworlds: np.ndarray | None = None) -> tuple[np.ndarray, bool]:
    """``z(w_s)`` for each world ``worlds`` (S, |O|, K) bool -> ((S, |O|) bool, unary?);
    ``rworlds`` (S, |O|, |O|, R): the relation atoms of the same worlds, when there are any.

    Unary forms (and/or/not over attribute atoms) are evaluated for all worlds at once through
    :func:`gal_ppl.logic.unary_formula`; others world by world with :func:`gal_ppl.logic.evaluate`
    (each distinct world once)."""
    cidx = problem.classifier_index()
    s, m = worlds.shape[0], worlds.shape[1]
    try:
        prop = unary_formula(form)
    except NotFactorizable:
        prop = None
    if prop is not None:
        missing = [a for a in prop.atoms if a not in cidx]
        if missing:
            raise UnsupportedProblem(f"mcsat: logical form {form} uses classifiers {missing} "
                                     f"that are not in the problem")
        out = prop.evaluate({a: worlds[:, :, cidx[a]] for a in prop.atoms})
        return np.broadcast_to(np.asarray(out, dtype=bool), (s, m)).copy(), True
    used = sorted(classifiers_of(form))
    missing = [c for c in used if c not in cidx]
    if missing:
        raise UnsupportedProblem(f"mcsat: logical form {form} uses classifiers {missing} "
                                 f"that are not in the problem")
    cols = [cidx[c] for c in used]
    sub = worlds[:, :, cols].reshape(s, -1)
    nr = len(problem.relations)
    if nr:
        if rworlds is None:
            raise UnsupportedProblem(f"mcsat: logical form {form} needs relation worlds")
        sub = np.concatenate([sub, rworlds.reshape(s, -1)], axis=1)
    uniq, inverse = np.unique(sub, axis=0, return_inverse=True)
    rows = np.zeros((len(uniq), m), dtype=bool)
    ids = problem.object_ids
    for r, row in enumerate(uniq):
        vals = row[:m * len(cols)].reshape(m, len(cols))
        truth = {(c, oid): bool(vals[o, j]) for j, c in enumerate(used)
                 for o, oid in enumerate(ids)}
        if nr:
            rv = row[m * len(cols):].reshape(m, m, nr)
            truth.update({(name, ids[a], ids[b]): bool(rv[a, b, j]) and a != b
                          for j, name in enumerate(problem.relations)
                          for a in range(m) for b in range(m)})
        sel = evaluate(form, problem.object_ids, truth)
        rows[r] = [oid in sel for oid in problem.object_ids]
    return rows[inverse.reshape(-1)], False
