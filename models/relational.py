"""The story for logical forms that couple objects (∃, binary relations), every atom a site.

    z          ~ Categorical(logits = log P(z | x))                   over the beam (N)
    w[o, c]    ~ Bernoulli(logits = logits[o, c])                     every classifier atom
    r_j[a, b]  ~ Bernoulli(logits = relation_logits[a, b, j])         every relation atom, a ≠ b
    G_o        = [o ∈ z(w, r)]                                        factor 0 / -inf

(Matuszek et al. 2012, eq. 1, with ``P(r | O)`` beside ``P(w | O)``; ``r_j(o, o)`` is false.)
``TraceEnum_ELBO(max_plate_nesting=1)`` sums every site out, so with the empty guide
``-differentiable_loss`` is exactly ``log P(G | x, O)`` and ``compute_marginals`` gives the
exact ``z``, ``w`` and ``r`` marginals.

Where the sites live is dictated by Pyro's *restriction 2* (no site outside a vectorised
plate may depend on an enumerated site inside it): the selection of ``x`` in
``λx.∃y.left_of(x,y) ∧ color(y,red)`` reads ``color(y, red)`` of *every* ``y``, so

- a classifier read at a bound variable or an object constant (``color(y, red)``) is
  **shared**: one scalar site ``w_<c>_<o>`` per object, outside the ``objects`` plate;
  a classifier read only at ``x`` is one vectorised site ``w_<c>`` inside the plate;
- a relation read only as ``r(x, y)`` (``x`` first) is one site ``r_<name>_col<y>`` per
  column ``y`` inside the plate (the value of ``r(x, y)`` for each plate element ``x``);
  any other use (``r(y, x)``, ``r(y, y')``) makes it shared: scalar sites ``r_<name>_<a>_<b>``.

Each top-level ``∃y`` with ``x`` free is an **OR-chain** under ``pyro.markov``:
``a_y = a_{y-1} ∨ body(x, y)``, one deterministic site per step (a 0/-inf Categorical), so
each step's factor touches only ``(a_{y-1}, a_y)`` and the atoms of ``body`` at ``y``;
the agreement factor ``[φ(x) = G_x]`` of form ``i`` is emitted at the chain's last step,
masked by ``z == i``. Closed sub-formulas (``∃y.shape(y, cube)``) and nested quantifiers are
unrolled directly over the shared sites.

Cost: the contraction enumerates the shared atoms jointly, ``2^g`` for ``g`` shared atoms
(``|O|`` per classifier read at ``y``, ``|O|(|O|-1)`` per shared relation), times
``N · |O|`` and small per-step tables: exponential in what the quantifiers couple, like the
``exact`` strategy's conditioning, so fine at a paper scene's size (a handful of objects)
and not at 50. Above ``max_shared`` shared atoms, or when the enumeration would need more
tensor dimensions than torch has, the story refuses with
:class:`~gal_ppl.grounding.UnsupportedForm` naming the form (``enum`` turns that into
``UnsupportedProblem``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import torch

from gal_ppl.errors import accepts
from gal_ppl.grounding import GroundingProblem, UnsupportedForm
from gal_ppl.logic import And, App, Const, E, Exists, Lam, LogicError, Not, Or, Var, atom_key, canonical, free_vars
from gal_ppl.models.base import Story

if TYPE_CHECKING:
    from pyro.poutine.runtime import InferDict

__all__ = [
    "MAX_ENUM_DIMS",
    "MAX_SHARED_ATOMS",
    "RelationalLayout",
    "RelationalStory",
    "relational_layout",
]

#: default limit on the shared atoms the story enumerates jointly (2^16 rows)
MAX_SHARED_ATOMS = 16
#: torch tensors have at most 64 dimensions; keep the enumeration dims (plus plate) below
MAX_ENUM_DIMS = 60


@dataclass
class RelationalLayout:
    """Where the story puts each atom family (see the module docstring).

    forms: the canonical forms; shared_u / shared_r: classifier / relation columns sampled as
    scalar sites outside the plate; why: column -> index of the first form that made it
    shared; chains: per form, its top-level ``∃`` nodes with ``x`` free (OR-chains).
    """

    forms: list
    shared_u: set = field(default_factory=set)
    shared_r: set = field(default_factory=set)
    why: dict = field(default_factory=dict)
    chains: list = field(default_factory=list)

    def shared_atoms(self, m: int) -> int:
        return len(self.shared_u) * m + len(self.shared_r) * m * (m - 1)

    def enum_dims(self, m: int, k: int, r: int) -> int:
        """Enumeration dims the model allocates: z, shared sites, plate sites, chain bits."""
        plate = (k - len(self.shared_u)) + (r - len(self.shared_r)) * m
        chain = max((2 * len(c) for c in self.chains), default=0)
        return 1 + self.shared_atoms(m) + plate + chain


def relational_layout(problem: GroundingProblem) -> RelationalLayout:
    """The :class:`RelationalLayout` of ``problem``'s beam (structural; UnsupportedForm for a
    form that is no ``λx.φ`` over entities or reads atoms the problem has no logits for)."""

    ucol = problem.classifier_index()
    rcol = problem.relation_index()
    lay = RelationalLayout(forms=[])
    for i, z in enumerate(problem.logical_forms):
        form = canonical(z)
        if not isinstance(form, Lam) or form.var.vtype != E:
            raise UnsupportedForm(f"{z} is not of the form λx.φ(x) over entities")
        lay.forms.append(form)
        _scan(form.body, {form.var: "x"}, z, ucol, rcol, lay, i)
        nodes: list = []

        def top(e, form=form, nodes=nodes):
            if isinstance(e, Exists):
                if form.var in free_vars(e):
                    nodes.append(e)
                return
            for c in e.children():
                top(c)

        top(form.body)
        lay.chains.append(list(dict.fromkeys(nodes)))
    return lay


def _scan(e, env: dict, z, ucol: dict, rcol: dict, lay: RelationalLayout, i: int) -> None:
    """Record which families must be shared (read away from the plate's own ``x``)."""

    if isinstance(e, (And, Or)):
        for a in e.args:
            _scan(a, env, z, ucol, rcol, lay, i)
    elif isinstance(e, Not):
        _scan(e.arg, env, z, ucol, rcol, lay, i)
    elif isinstance(e, Exists):
        if e.var.vtype != E:
            raise UnsupportedForm(f"{z}: ∃ over type {e.var.vtype} (only entities)")
        _scan(e.body, {**env, e.var: "b"}, z, ucol, rcol, lay, i)
    elif isinstance(e, App):
        _scan_atom(e, env, z, ucol, rcol, lay, i)
    elif isinstance(e, Const):
        raise UnsupportedForm(f"{z}: a proposition {e} without entities has no probability")
    else:
        raise UnsupportedForm(f"{z}: cannot evaluate {e}")


def _scan_atom(e: App, env: dict, z, ucol: dict, rcol: dict, lay: RelationalLayout, i: int) -> None:
    """:func:`_scan` of one atom: a classifier or relation read away from ``x`` is shared."""
    try:
        name, ents = atom_key(e)
    except LogicError as exc:
        raise UnsupportedForm(f"{z}: {exc}") from exc
    kinds = []
    for a in ents:
        if isinstance(a, Var) and a in env:
            kinds.append(env[a])
        elif isinstance(a, Const):
            kinds.append("b")
        else:
            raise UnsupportedForm(f"{z}: cannot ground entity term {a}")
    if len(ents) == 1:
        if name not in ucol:
            raise UnsupportedForm(f"logical form {z} reads classifier {name!r}, which the "
                                  f"problem has no logits for (problem.classifiers)")
        if kinds[0] == "b":
            lay.shared_u.add(ucol[name])
            lay.why.setdefault(("u", ucol[name]), i)
    elif len(ents) == 2:
        if name not in rcol:
            raise UnsupportedForm(f"logical form {z} reads relation {name!r}, which the "
                                  f"problem has no relation logits for (problem.relations)")
        if ents[0] == ents[1]:
            return                                   # r(v, v): the diagonal, false
        if kinds != ["x", "b"]:
            lay.shared_r.add(rcol[name])
            lay.why.setdefault(("r", rcol[name]), i)
    else:
        raise UnsupportedForm(f"{z}: atom {e} relates {len(ents)} entities (at most 2)")


class _Sites:
    """The sampled values of one model run and the evaluation of formulas over them."""

    def __init__(self, problem, lay, wp, ws, rp, rs):
        self.m = problem.num_objects
        self.oidx = {o: j for j, o in enumerate(problem.object_ids)}
        self.ucol, self.rcol = problem.classifier_index(), problem.relation_index()
        self.lay, self.wp, self.ws, self.rp, self.rs = lay, wp, ws, rp, rs
        self._stack: dict = {}
        self.true = torch.ones((), dtype=torch.bool)
        self.false = torch.zeros((), dtype=torch.bool)
        self.objs = torch.arange(self.m)

    def stack(self, key, parts):
        """Scalar sites of the objects side by side along the plate dim (cached)."""
        if key not in self._stack:
            parts = torch.broadcast_tensors(*parts)
            # an enumerated value already has the plate's dim (size 1) rightmost: fill it
            self._stack[key] = (torch.stack(parts) if parts[0].dim() == 0 else
                                torch.cat(parts, dim=-1))
        return self._stack[key]

    def ent(self, a, env):
        if isinstance(a, Var):
            return env[a]
        if a.name not in self.oidx:
            raise UnsupportedForm(f"entity constant {a.name!r} names no object of the scene")
        return self.oidx[a.name]

    def unary(self, col, j):
        if j == "x":
            if col in self.lay.shared_u:
                return self.stack(("u", col), [self.ws[col][o] for o in range(self.m)])
            return self.wp[col]
        return self.ws[col][j]

    def relation(self, col, a, b):
        m = self.m
        if a == "x" and b == "x":
            return self.false
        if col not in self.lay.shared_r:             # a == "x", b an object: column site
            return self.rp[col][b] & (self.objs != b)
        rs = self.rs[col]
        if a == "x":
            return self.stack(("c", col, b), [rs.get((o, b), self.false) for o in range(m)])
        if b == "x":
            return self.stack(("r", col, a), [rs.get((a, o), self.false) for o in range(m)])
        return rs.get((a, b), self.false)

    def eval(self, e, env: dict, chained: dict):
        """``φ`` as a bool tensor (plate dim last where it depends on ``x``)."""

        if e in chained:
            return chained[e]
        if isinstance(e, And):
            out = self.true
            for a in e.args:
                out = out & self.eval(a, env, chained)
            return out
        if isinstance(e, Or):
            out = self.false
            for a in e.args:
                out = out | self.eval(a, env, chained)
            return out
        if isinstance(e, Not):
            return ~self.eval(e.arg, env, chained)
        if isinstance(e, Exists):
            out = self.false
            for y in range(self.m):
                out = out | self.eval(e.body, {**env, e.var: y}, chained)
            return out
        if isinstance(e, App):
            name, ents = atom_key(e)
            idx = [self.ent(a, env) for a in ents]
            if len(ents) == 1:
                return self.unary(self.ucol[name], idx[0])
            return self.relation(self.rcol[name], idx[0], idx[1])
        raise UnsupportedForm(f"cannot evaluate {e}")


class RelationalStory(Story):
    """Every atom an enumerated site, ∃ as OR-chains: exact for every form the logic has.

    max_shared: the largest number of shared atoms (enumerated jointly, cost ``2^g``) the
    story accepts; beyond it, or beyond the tensor dimensions torch has, it refuses with
    :class:`~gal_ppl.grounding.UnsupportedForm` naming the form. Edit :meth:`agreement` for
    another observation model. Sites: ``z``, ``w_<c>`` / ``w_<c>_<o>``, ``r_<name>_col<y>`` /
    ``r_<name>_<a>_<b>`` (object indices), chain bits ``a<i>_<n>_<y>``.
    """

    name = "relational"
    has_w_sites = True
    has_r_sites = True

    def __init__(self, max_shared: int = MAX_SHARED_ATOMS):
        if not isinstance(max_shared, int) or isinstance(max_shared, bool) or max_shared < 0:
            raise ValueError(f"RelationalStory max_shared must be a non-negative integer, "
                             f"got {max_shared!r}")
        self.max_shared = max_shared

    def layout(self, problem: GroundingProblem) -> RelationalLayout:
        """:func:`relational_layout`, checked against the size limits (UnsupportedForm)."""
        lay = relational_layout(problem)
        m, k, r = problem.num_objects, len(problem.classifiers), len(problem.relations)
        g = lay.shared_atoms(m)
        if g > self.max_shared or lay.enum_dims(m, k, r) > MAX_ENUM_DIMS:
            blame = sorted(lay.why.values())
            form = problem.logical_forms[blame[0]] if blame else problem.logical_forms[0]
            raise UnsupportedForm(
                f"the relational story would enumerate {g} shared atoms jointly (2^{g} rows, "
                f"{lay.enum_dims(m, k, r)} tensor dims) over {m} objects, more than max_shared="
                f"{self.max_shared} (or {MAX_ENUM_DIMS} dims): logical form {form} couples the "
                f"objects; use the 'exact' or 'mcsat' strategy")
        return lay

    def supports(self, problem: GroundingProblem) -> bool:
        return accepts(lambda: self.layout(problem), UnsupportedForm)

    def model(self, problem: GroundingProblem) -> None:
        import pyro  # noqa: PLC0415  pyro is imported only when a story runs
        import pyro.distributions as dist  # noqa: PLC0415  pyro is imported only when a story runs

        lay = self.layout(problem)
        if problem.target is None:
            raise ValueError("the relational story needs problem.target (G) to condition on")
        target = problem.target.to(torch.bool)
        dtype = problem.logits.dtype
        m = problem.num_objects
        names, rels = problem.classifiers, problem.relations
        lg = problem.logits
        rl = (problem.relation_logits if problem.relation_logits is not None
              else torch.zeros((m, m, 0), dtype=dtype))
        enum: InferDict = {"enumerate": "parallel"}
        zero = torch.zeros((), dtype=dtype)

        z = pyro.sample("z", dist.Categorical(logits=problem.log_prior), infer=enum)
        ws = {k: [pyro.sample(f"w_{names[k]}_{o}", dist.Bernoulli(logits=lg[o, k]),
                              infer=enum).bool() for o in range(m)] for k in sorted(lay.shared_u)}
        rs = {j: {(a, b): pyro.sample(f"r_{rels[j]}_{a}_{b}", dist.Bernoulli(logits=rl[a, b, j]),
                                      infer=enum).bool()
                  for a in range(m) for b in range(m) if a != b} for j in sorted(lay.shared_r)}
        with pyro.plate("objects", m, dim=-1):
            wp = {k: pyro.sample(f"w_{names[k]}", dist.Bernoulli(logits=lg[:, k]), infer=enum).bool()
                  for k in range(len(names)) if k not in lay.shared_u}
            # column y of a plate relation: r(x, y) for every x (the diagonal is masked false)
            rp = {j: [pyro.sample(f"r_{rels[j]}_col{y}", dist.Bernoulli(logits=rl[:, y, j]),
                                  infer=enum).bool() for y in range(m)]
                  for j in range(len(rels)) if j not in lay.shared_r}
            sites = _Sites(problem, lay, wp, ws, rp, rs)
            for i, form in enumerate(lay.forms):
                if not math.isfinite(float(problem.log_prior[i].detach())):
                    continue           # no prior mass: the form never contributes
                x = {form.var: "x"}

                def emit(chained, i=i, form=form, x=x):
                    sel = sites.eval(form.body, x, chained)
                    pyro.factor(f"G_form{i}", torch.where(z == i, self.agreement(
                        sel, target).to(dtype), zero))

                nodes = lay.chains[i]
                if not nodes:
                    emit({})
                    continue
                acc: dict = {}
                for y in pyro.markov(range(m)):
                    for n, node in enumerate(nodes):
                        v = sites.eval(node.body, {**x, node.var: y}, {})
                        nxt = v if y == 0 else (acc[node] | v)
                        acc[node] = _deterministic(f"a{i}_{n}_{y}", nxt, dtype)
                    if y == m - 1:
                        emit(dict(acc))

    def unpack_marginals(self, problem: GroundingProblem, marginals) -> tuple[torch.Tensor,
                                                                              torch.Tensor | None]:
        """``(P(w = 1 | G) (|O|, K), P(r = 1 | G) (|O|, |O|, R) or None)`` from the site
        marginals of ``compute_marginals`` (diagonal of ``r`` zero)."""
        lay = relational_layout(problem)
        m, dtype = problem.num_objects, problem.logits.dtype

        def p1(name):
            return marginals[name].probs.detach().to(dtype).reshape(-1)

        w = torch.zeros(m, len(problem.classifiers), dtype=dtype)
        for k, c in enumerate(problem.classifiers):
            w[:, k] = torch.cat([p1(f"w_{c}_{o}") for o in range(m)]) if k in lay.shared_u \
                else p1(f"w_{c}").expand(m)
        if not problem.relations:
            return w, None
        r = torch.zeros(m, m, len(problem.relations), dtype=dtype)
        for j, name in enumerate(problem.relations):
            for b in range(m):
                if j in lay.shared_r:
                    for a in range(m):
                        if a != b:
                            r[a, b, j] = p1(f"r_{name}_{a}_{b}")[0]
                else:
                    r[:, b, j] = p1(f"r_{name}_col{b}").expand(m)
        r = r * (1 - torch.eye(m, dtype=dtype))[:, :, None]
        return w, r

    def __repr__(self) -> str:
        return f"RelationalStory(max_shared={self.max_shared})"


def _deterministic(name: str, value: torch.Tensor, dtype) -> torch.Tensor:
    """A site equal to ``value`` (bool) with probability one: a Categorical over {0, 1} with
    logits 0 / -inf (exact; a 0/1 Bernoulli's logits would be clamped)."""
    import pyro  # noqa: PLC0415  pyro is imported only when a story runs
    import pyro.distributions as dist  # noqa: PLC0415  pyro is imported only when a story runs

    zero = torch.zeros((), dtype=dtype)
    ninf = zero - math.inf
    logits = torch.stack([torch.where(value, ninf, zero), torch.where(value, zero, ninf)], dim=-1)
    return pyro.sample(name, dist.Categorical(logits=logits, validate_args=False),
                       infer={"enumerate": "parallel"}).bool()
