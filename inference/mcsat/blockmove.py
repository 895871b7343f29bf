"""A form-jumping block move for MC-SAT on grounding problems whose forms factorise over objects.

Why: with ``G`` known, the posterior of the joint model (Matuszek et al. 2012, eq. 1),

    π(z = i, w) ∝ p_i · Π_o P(w_o | o) · [φ_i(w_o) = G_o],

has one mode per logical form, and forms like ``λx.red(x)`` and ``λx.¬red(x)`` accept disjoint
sets of worlds: MC-SAT's local moves would have to flip many ``w`` at once to change ``z``, so
its chains stay where they started (docs/mcsat.md). This move changes ``z`` and the ``w`` it
constrains together.

The move, from state ``(i, w)`` (``A_i`` the classifiers form ``i`` reads, ``p_i = P(z_i|x)``,
``Z_jo = P(φ_j(w_o) = G_o | o)`` under the classifier prior, ``L_j = p_j Π_o Z_jo``):

1. propose a form ``j ~ q(j | i)``;
2. redraw a block ``R`` of classifier columns, the same set for the move and its reverse: for
   every object ``o``, ``w[o, A_j]`` from the prior restricted to ``φ_j(w_o) = G_o`` (a
   categorical over the ``2^|A_j|`` assignments of the form's atoms: per object, because
   ``φ_j`` reads only ``o``'s own classifiers) and ``w[o, R \\ A_j]`` from the prior; every
   other ``w`` stays. ``block="all"`` (default): ``R`` is every sampled column, so an accepted
   move draws ``w`` afresh from ``π(w | z = j)``; ``block="forms"``: ``R = A_i ∪ A_j`` (the least
   that lets ``z`` jump), the rest left to MC-SAT, whose local moves mix the ``w`` inside
   Tseitin gates slowly (measured in ``benchmarks/mcsat_convergence.py``);
3. accept with Metropolis–Hastings probability. The proposal density is
   ``q(j|i) Π_o P(w'_{oR}) [φ_j(w'_o) = G_o] / Z_jo``; in the ratio against the reverse move (which
   redraws the same ``R``) the prior terms of ``w`` cancel, leaving

       α = min(1, L_j q(i|j) / (L_i q(j|i))),

   which does not depend on ``w`` at all: ``L`` is computed once per problem.

``proposal="posterior"`` takes ``q(j|i) ∝ L_j``, the exact posterior of ``z``: ``α = 1``, every
move is accepted and ``z`` is redrawn exactly each step (a blocked Gibbs update of
``(z, w[:, R])``; with ``block="all"`` an exact independent draw of ``(z, w)``, so for
factorising beams the move alone would be an exact sampler, the closed form of
:mod:`gal_ppl.inference.exact` in disguise). ``proposal="prior"`` takes ``q(j|i) = p_j``
(the parser's distribution) and accepts with ``min(1, Π_o Z_jo / Π_o Z_io)``. Either way the
move leaves ``π`` invariant, and composing it with the MC-SAT step (which also leaves ``π``
invariant) keeps the chain exact.

After the move the Tseitin auxiliaries of the CNF (:func:`gal_ppl.logic.selection_cnf`) are
recomputed from ``w`` (each is an and/or gate of literals, evaluated in order of depth), so
the state satisfies every hard clause again. :meth:`FormJump.build` refuses (returns a reason)
when some form with ``p_i > 0`` does not factorise over objects (``exists``, relations) or has
too many atoms; MC-SAT then runs without the move.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from gal_ppl.logic import NotFactorizable, unary_formula

__all__ = ["FormJump", "Gate", "parse_gates"]

MAX_ATOMS = 12   # 2^12 assignments per object and form at most


@dataclass(frozen=True)
class Gate:
    """Tseitin auxiliary ``var ↔ AND(inputs)`` (``is_and``) or ``OR(inputs)``; 1-based literals."""

    var: int
    is_and: bool
    inputs: tuple[int, ...]


def parse_gates(clauses, aux: dict[int, int], local: dict[int, int]) -> list[Gate] | None:
    """The gates of one form's :func:`selection_cnf` (``clauses`` over its local variables,
    ``aux`` local aux variable -> creation number, ``local`` local -> global variable), or
    None when the definitions do not have the equivalence shape (then no move)."""
    owned: dict[int, list[tuple[int, ...]]] = {}
    for clause in clauses:
        if len(clause) < 2:
            continue
        mine = [abs(l) for l in clause if abs(l) in aux]
        if not mine:
            return None
        owned.setdefault(max(mine, key=aux.__getitem__), []).append(tuple(clause))
    gates = []
    for g in sorted(owned, key=aux.__getitem__):
        cl = owned[g]
        long = [c for c in cl if len(c) >= 3]
        if len(long) != 1:
            return None
        (top,) = long
        is_and = g in top
        inputs = tuple(-l for l in top if l != g) if is_and else tuple(l for l in top if l != -g)
        want = {tuple(sorted((-g, l))) for l in inputs} if is_and else \
            {tuple(sorted((g, -l))) for l in inputs}
        if {tuple(sorted(c)) for c in cl if len(c) == 2} != want or len(cl) != len(inputs) + 1:
            return None
        sign = lambda l: (1 if l > 0 else -1) * local[abs(l)]
        gates.append(Gate(local[g], is_and, tuple(sign(l) for l in inputs)))
    return gates


class FormJump:
    """The block move of the module docstring, on MC-SAT states (chains, V+1) bool.

    Build with :meth:`build`; :meth:`bind` maps it onto the variables of the CNF that is
    actually sampled (a union of components); calling the bound move updates states in place
    and returns the number of accepted moves and of moves that changed ``z``.
    """

    def __init__(self, zvars, wvars, tables, log_l, log_p, gates, prior_p, proposal, block):
        self.zvars, self.wvars = zvars, wvars          # 0-based global (N,), (|O|, K)
        self.tables = tables                           # per form: (cols, assignments, cdf) or None
        self.log_l, self.log_p = log_l, log_p          # (N,) log L_j, log p_j
        self.gates, self.prior_p, self.proposal, self.block = gates, prior_p, proposal, block
        n = len(zvars)
        self.atom_mask = np.zeros((n, wvars.shape[1]), dtype=bool)
        for j, t in enumerate(tables):
            if t is not None:
                self.atom_mask[j, t[0]] = True
        logq = log_l if proposal == "posterior" else log_p
        top = logq[np.isfinite(logq)].max()
        q = np.where(np.isfinite(logq), np.exp(logq - top), 0.0)
        self.q = q / q.sum()
        self.cum_q = np.cumsum(self.q)

    @staticmethod
    def build(problem, layout: dict, proposal: str = "posterior",
              block: str = "all") -> FormJump | str:
        """The move for ``problem`` (``G`` set) and :func:`~gal_ppl.inference.mcsat.problem_cnf`'s
        layout, or a string saying why there is none."""
        if proposal not in ("posterior", "prior"):
            raise ValueError(f"FormJump proposal must be 'posterior' or 'prior', got {proposal!r}")
        if block not in ("all", "forms"):
            raise ValueError(f"FormJump block must be 'all' or 'forms', got {block!r}")
        if layout.get("gates") is None:
            return "the CNF's auxiliaries are not plain and/or definitions"
        log_p = problem.log_prior.detach().double().cpu().numpy()
        l = problem.logits.detach().double().cpu().numpy()
        target = problem.target.cpu().numpy().astype(bool)
        with np.errstate(divide="ignore"):
            lp1, lp0 = -np.logaddexp(0.0, -l), -np.logaddexp(0.0, l)   # log σ(±l)
        cidx = problem.classifier_index()
        tables, log_l = [], np.full(len(log_p), -math.inf)
        for j, form in enumerate(problem.logical_forms):
            if not np.isfinite(log_p[j]):
                tables.append(None)
                continue
            try:
                prop = unary_formula(form)
            except NotFactorizable:
                return f"logical form {j} ({form}) does not factorise over objects"
            if len(prop.atoms) > MAX_ATOMS:
                return f"logical form {j} ({form}) reads more than {MAX_ATOMS} classifiers"
            cols = np.array([cidx[a] for a in prop.atoms], dtype=np.int64)
            a = len(cols)
            assign = ((np.arange(2 ** a)[:, None] >> np.arange(a)[None, :]) & 1).astype(bool)
            phi = np.broadcast_to(np.asarray(prop.evaluate(
                {name: assign[:, k] for k, name in enumerate(prop.atoms)}), dtype=bool), (2 ** a,))
            lw = np.where(assign[None], lp1[:, cols][:, None], lp0[:, cols][:, None]).sum(-1)
            lw = np.where(phi[None, :] == target[:, None], lw, -math.inf)     # (|O|, 2^a)
            top = lw.max(axis=1, keepdims=True)
            ok = np.isfinite(top[:, 0])
            pr = np.where(ok[:, None], np.exp(lw - np.where(ok, top[:, 0], 0.0)[:, None]), 0.0)
            z = pr.sum(axis=1)
            with np.errstate(divide="ignore", invalid="ignore"):
                log_l[j] = log_p[j] + float(np.sum(np.log(z) + top[:, 0])) if ok.all() else -math.inf
                cdf = np.cumsum(pr / np.where(z > 0, z, 1.0)[:, None], axis=1)
            tables.append((cols, assign, cdf))
        if not np.isfinite(log_l).any():
            return "no logical form can select G"
        return FormJump(layout["z"] - 1, layout["w"] - 1, tables, log_l, log_p, layout["gates"],
                        1.0 / (1.0 + np.exp(-l)), proposal, block)

    def bind(self, variables: np.ndarray) -> _BoundJump | None:
        """The move on a CNF restricted to ``variables`` (0-based global, in the restricted
        order), or None when ``z``, a ``w`` read by a form that can select ``G``, or an input of
        a sampled gate is not among them. Variables outside (other components, e.g. the ``w``
        that only forms inconsistent with ``G`` read) are independent of ``z`` and untouched."""
        top = max(int(variables.max()), int(self.wvars.max()) if self.wvars.size else 0,
                  int(self.zvars.max()))
        pos = np.full(top + 2, -1)
        pos[variables] = np.arange(len(variables))
        live = self.atom_mask[np.isfinite(self.log_l)].any(axis=0)
        gates = [g for g in self.gates if pos[g.var - 1] >= 0]
        need = [self.zvars, self.wvars[:, live].ravel(),
                np.array([abs(v) - 1 for g in gates for v in g.inputs], dtype=np.int64)]
        if any((pos[n] < 0).any() for n in need if n.size):
            return None
        return _BoundJump(self, pos, gates)


class _BoundJump:
    def __init__(self, move: FormJump, pos: np.ndarray, gates: list[Gate]):
        self.m = move
        self.z = pos[move.zvars]
        self.sampled = pos[move.wvars] >= 0             # (|O|, K) w in this CNF
        # local w; those outside this CNF point at the padding column (always False, kept)
        self.w = np.where(self.sampled, pos[move.wvars], int((pos >= 0).sum()))
        # gates by depth: level 0 reads only w, level d reads auxiliaries of levels < d
        depth: dict[int, int] = {}
        for g in gates:
            depth[g.var] = 1 + max((depth.get(abs(v), 0) for v in g.inputs), default=0)
        self.levels = []
        for d in sorted(set(depth.values())):
            gs = [g for g in gates if depth[g.var] == d]
            width = max(len(g.inputs) for g in gs)
            var = np.zeros((len(gs), width), dtype=np.int64)
            sgn = np.ones((len(gs), width), dtype=bool)
            valid = np.zeros((len(gs), width), dtype=bool)
            for r, g in enumerate(gs):
                var[r, : len(g.inputs)] = [pos[abs(v) - 1] for v in g.inputs]
                sgn[r, : len(g.inputs)] = [v > 0 for v in g.inputs]
                valid[r, : len(g.inputs)] = True
            out = pos[np.array([g.var - 1 for g in gs])]
            is_and = np.array([g.is_and for g in gs])
            self.levels.append((out, var, sgn, valid, is_and))

    def __call__(self, x: np.ndarray, rng: np.random.Generator) -> tuple[int, int]:
        m = self.m
        c = x.shape[0]
        cur = np.argmax(x[:, self.z], axis=1)
        prop = np.minimum(np.searchsorted(m.cum_q, rng.random(c), side="right"), len(m.q) - 1)
        if m.proposal == "posterior":
            accept = np.ones(c, dtype=bool)
        else:   # α = min(1, L_j p_i / (L_i p_j))
            with np.errstate(invalid="ignore"):
                log_a = (m.log_l[prop] - m.log_p[prop]) - (m.log_l[cur] - m.log_p[cur])
            accept = np.log(rng.random(c)) < np.nan_to_num(log_a, nan=-math.inf)
        w = x[:, self.w]                                               # (C, |O|, K)
        if m.block == "forms":   # R = A_i ∪ A_j
            redraw = ((m.atom_mask[cur] | m.atom_mask[prop]) & ~m.atom_mask[prop])[:, None, :]
        else:                    # R = every sampled w
            redraw = self.sampled[None] & ~m.atom_mask[prop][:, None, :]
        fresh = rng.random(w.shape) < m.prior_p[None]
        w = np.where(accept[:, None, None] & redraw, fresh, w)
        for j in np.unique(prop[accept]):
            rows = np.flatnonzero(accept & (prop == j))
            cols, assign, cdf = m.tables[j]
            if not len(cols):
                continue
            u = rng.random((len(rows), cdf.shape[0]))
            idx = np.minimum((u[:, :, None] >= cdf[None]).sum(-1), cdf.shape[1] - 1)
            w[rows[:, None, None], np.arange(cdf.shape[0])[None, :, None], cols[None, None, :]] = assign[idx]
        x[:, self.w] = np.where(self.sampled[None], w, x[:, self.w])
        zs = np.where(accept, prop, cur)
        x[:, self.z] = np.arange(len(self.z))[None, :] == zs[:, None]
        for out, var, sgn, valid, is_and in self.levels:
            lit = x[:, var] == sgn                                     # (C, G, L)
            x[:, out] = np.where(is_and, (lit | ~valid).all(-1), (lit & valid).any(-1))
        return int(accept.sum()), int((zs != cur).sum())
