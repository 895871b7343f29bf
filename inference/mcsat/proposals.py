"""The importance proposals of :mod:`gal_ppl.inference.mcsat.evidence`, over one form's shared atoms ``s``.

Every product component is a vector of **log-odds**, never of probabilities: a Bernoulli's two
sides are ``log σ(l)`` and ``log σ(−l)``, so an atom with logit ``+40`` has its false side
``−40``, not the ``log(1 − p)`` of a ``p`` that rounded to 1 (:func:`bern_logpmf`; issue 22,
the complement class). The components:

- the prior ``P(s)`` (the atoms' own logits);
- :func:`mean_field`: the damped mean-field fit of ``P(s) c(s)``;
- :class:`Witness`, the **witness proposal** (issue 22, item 5). Given the pointing evidence,
  an object ``x`` whose factor ``P(φ(x) = G_x | s)`` is below 1/2 with every shared atom off
  and grows when one atom ``a`` is on (a selected object of ``∃y.ψ(x,y)``; an unselected one of
  a negated ``∃``) needs a witness; its gain ``γ_xa = P(φ(x) = G_x | e_a) − P(φ(x) = G_x | 0)``
  (``e_a``: only ``a`` on; for ``ψ = left_of(x,y) ∧ red(y)``, ``P(left_of(x,y))``). The base
  product ``q`` is the mean-field fit of ``P(s)`` times the factors of the objects that need no
  witness (exact where those factors are products over the atoms, as the unselected objects' of
  a positive ``∃`` are). The objects choose in turn: object ``j`` takes atom ``a`` with weight
  ``q_a γ_ja`` if it is new (``P(ψ(x,y))`` under ``q``), ``γ_ja`` if an earlier object chose it
  (it costs no ``q_a`` again), each times the look-ahead ``Π_{k>j} Z_k(F ∪ {a})`` (``Z_k``: the
  later object's total weight once ``a`` is on), so a first choice that also witnesses the later
  objects is preferred as the target prefers it. The chosen atoms are set on, the others drawn
  from ``q``: every draw reproduces ``G``.

The witness component's density at ``s`` is its exact marginal: ``q(s)`` times the sum, over the
witness tuples drawn from the atoms on in ``s``, of the tuple's probability times
``Π_{a ∈ tuple} 1/q_a``, summed per distinct state. Where more than :data:`MAX_TUPLES` tuples (or
none) exist the component claims density 0: the mixture's density there is the other
components' (the prior's share covers every state), and a witness draw that lands there gets
importance weight 0. That keeps every weight's expectation exact (``E_Q[r f] = E_P[f]``: the
component's density is the probability of its own draws, restricted to the states it claims),
so the self-normalised ratio of :mod:`~gal_ppl.inference.mcsat.evidence` stays a weighted
average of ``c(s) ∈ [0, 1]`` (``P̂ ≤ 1``) and its error estimates keep their meaning. Where no
object needs a witness (e.g. ``∀``), more than :data:`MAX_WITNESSES` do, or the scoring rows cost
too much, the component is left out (``None``).

:func:`mixture` draws a fixed number from each component (stratified) and returns the
balance-heuristic density ``Σ_c w_c q_c(s)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

# the per-object conditional factors given rows of the shared atoms; shared with
# grounding/cardinality.py, which uses it the same way
from gal_ppl.grounding.coupled_eval import PlanEvaluator

__all__ = ["Witness", "bern_logpmf", "log_sigmoid", "logit_of", "mean_field", "mixture", "witness_proposal"]

#: the most elements (rows x per-row cost) a proposal's construction may evaluate
MAX_ELEMENTS = 4e7
#: the most witness tuples summed for a row's exact marginal density
MAX_TUPLES = 1024
#: the most objects given a witness (past it the tuples of a row are too many to sum)
MAX_WITNESSES = 6
#: an object needs a witness when its factor with every shared atom off is below this
NEED = 0.5


def log_sigmoid(x: np.ndarray) -> np.ndarray:
    """``log σ(x)``, accurate at both ends."""
    return -np.logaddexp(0.0, -np.asarray(x, float))


def logit_of(p: np.ndarray, floor: float) -> np.ndarray:
    """Log-odds of probabilities kept in ``[floor, 1 − floor]`` (a proposal's deliberate floor)."""
    p = np.clip(np.asarray(p, float), floor, 1 - floor)
    return np.log(p) - np.log1p(-p)


def bern_logpmf(s: np.ndarray, logit: np.ndarray) -> np.ndarray:
    """``Σ_a log P(s_a)`` under independent Bernoullis of log-odds ``logit`` (both sides from the
    log-odds: ``log σ(l)``, ``log σ(−l)``)."""
    return np.where(s, log_sigmoid(logit), log_sigmoid(-np.asarray(logit, float))).sum(axis=-1)


@dataclass
class Witness:
    """The witness component (module docstring): base log-odds (g,), the objects that need a
    witness (X,), in the order they choose, and their gains (X, g): how much turning atom ``a``
    on alone raises the object's factor."""

    base: np.ndarray
    objects: np.ndarray
    gain: np.ndarray

    def __post_init__(self):
        self._log_rho = -log_sigmoid(self.base)              # log 1/q_a >= 0
        q, nq = np.exp(log_sigmoid(self.base)), np.exp(log_sigmoid(-self.base))
        self._score = q[None, :] * self.gain                 # a new witness: q_a · gain
        self._extra = nq[None, :] * self.gain                # reusing one costs no q_a: gain − score
        self._total = self._score.sum(axis=1)                # (X,)

    def _weights(self, j: int, used: np.ndarray) -> np.ndarray:
        """Object ``j``'s unnormalised choice weights (B, g) given the atoms ``used`` (B, g)
        chosen before it: ``gain`` for a used atom, ``q_a · gain`` for a new one, each times the
        look-ahead ``Π_{k>j} Z_k(used ∪ {a})``, ``Z_k(F) = Σ_a score_ka + Σ_{a ∈ F} extra_ka``
        (the later objects' total weight once ``a`` is on: a first choice that also witnesses
        the later objects is preferred, as the target prefers it)."""
        w = np.where(used, self.gain[j][None, :], self._score[j][None, :])
        for k in range(j + 1, len(self.objects)):
            zk = self._total[k] + (used * self._extra[k][None, :]).sum(axis=1)
            w = w * (zk[:, None] + np.where(used, 0.0, self._extra[k][None, :]))
        return w

    def draw(self, u: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Draws given uniforms ``u`` (n, g) for the base atoms: the base product, then the
        objects choose their witnesses in turn (:meth:`_weights`) and those atoms are set on."""
        n, g = u.shape
        s = u < np.exp(log_sigmoid(self.base))[None, :]
        v = rng.random((n, len(self.objects)))
        used = np.zeros((n, g), dtype=bool)
        rows = np.arange(n)
        for j in range(len(self.objects)):
            cdf = np.cumsum(self._weights(j, used), axis=1)
            a = np.minimum((cdf <= (v[:, j] * cdf[:, -1])[:, None]).sum(axis=1), g - 1)
            used[rows, a] = True
        return s | used

    def log_density(self, s: np.ndarray) -> np.ndarray:
        """The exact marginal log-density of the draws at ``s``: ``log q_base(s)`` plus the log of
        the sum over the witness tuples ``t`` drawn from the atoms on in ``s`` of their
        probability times ``Π_{a ∈ t} 1/q_a``; ``-inf`` where no tuple exists or more than
        :data:`MAX_TUPLES` do (there the component claims no density: the mixture's other
        components cover those rows, and a witness draw there gets weight 0)."""
        out = np.full(len(s), -math.inf)
        live = self.gain > 0
        pats, inv = np.unique(s, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        x = len(self.objects)
        for k, on in enumerate(pats):
            idx = np.flatnonzero(on)
            cand = [idx[live[j, idx]] for j in range(x)]
            count = math.prod(len(c) for c in cand)
            if count == 0 or count > MAX_TUPLES:
                continue
            tup = np.array(np.meshgrid(*cand, indexing="ij")).reshape(x, -1).T    # (T, X)
            rows = np.arange(len(tup))
            used = np.zeros((len(tup), len(on)), dtype=bool)
            lp = np.zeros(len(tup))
            for j in range(x):
                w = self._weights(j, used)
                lp += np.log(w[rows, tup[:, j]]) - np.log(w.sum(axis=1))
                used[rows, tup[:, j]] = True
            out[inv == k] = float(np.logaddexp.reduce(lp + used @ self._log_rho))
        return bern_logpmf(s, self.base) + out


def mixture(components: list, n: int, rng: np.random.Generator, details: bool = False):
    """``n`` draws from a mixture of ``(name, weight, log-odds (g,) or Witness)`` components and
    the mixture's log-density at each (``+inf`` for a witness draw where that component claims
    none: its importance weight ``P(s) / density`` is 0; module docstring); with ``details``,
    also every component's own log-density at the draws (C, n) and the component of each draw.
    The draws are stratified (deterministic mixture sampling, Owen & Zhou 2000): ``n w_c`` of
    them from component ``c``, in random order; with the balance-heuristic density every
    weight's expectation is still exact, and the number of draws per component no longer adds
    its binomial noise to the self-normalised ratio."""
    wts = np.array([c[1] for c in components], float)
    wts = wts / wts.sum()
    which = rng.choice(len(components), size=n, p=wts)
    if len(components) > 1:     # stratified: n w_c draws from component c (largest remainder)
        counts = np.floor(n * wts).astype(int)
        counts[np.argsort(n * wts - counts)[::-1][: n - counts.sum()]] += 1
        which = rng.permutation(np.repeat(np.arange(len(components)), counts))
    specs = [c[2] for c in components]
    g = len(specs[0].base if isinstance(specs[0], Witness) else specs[0])
    u = rng.random((n, g))
    s = np.zeros((n, g), dtype=bool)
    for c, spec in enumerate(specs):
        idx = np.flatnonzero(which == c)
        if isinstance(spec, Witness):
            s[idx] = spec.draw(u[idx], rng)
        else:
            s[idx] = u[idx] < np.exp(log_sigmoid(spec))[None, :]
    dens = np.stack([spec.log_density(s) if isinstance(spec, Witness) else bern_logpmf(s, spec)
                     for spec in specs])
    logq = np.logaddexp.reduce(np.log(wts)[:, None] + dens, axis=0)
    logq = np.where(np.isneginf(dens[which, np.arange(n)]), math.inf, logq)
    return (s, logq, dens, which) if details else (s, logq)


def mean_field(t, iters: int = 12) -> np.ndarray | None:
    """Log-odds of the damped mean-field fixed point of ``P(s) c(s)`` for a target ``t``
    (:class:`gal_ppl.inference.mcsat.evidence._Target`: per-atom log-odds ``logit + log c(q,
    s_a=1) − log c(q, s_a=0)`` with ``c`` at fractional ``q``), kept in ``[1e-6, 1 − 1e-6]``;
    None when the exact per-atom flips would cost more than :data:`MAX_ELEMENTS`."""
    g = len(t.atoms)
    m = len(t.problem.object_ids)
    per_row = float(m) ** (1 + t.plan.depth) * (2 ** len(t.plan.closed))
    if 2 * g * per_row > MAX_ELEMENTS:
        return None
    q = t.prior().copy()
    eye = np.eye(g, dtype=bool)
    for _ in range(iters):
        hi = np.where(eye, 1.0, q[None, :])
        lo = np.where(eye, 0.0, q[None, :])
        lc = t.log_c(np.concatenate([hi, lo])).numpy()
        with np.errstate(invalid="ignore"):
            delta = lc[:g] - lc[g:]
        delta = np.where(np.isnan(delta), 0.0, np.clip(delta, -50, 50))
        new = np.exp(log_sigmoid(t.lg + delta))
        if np.abs(new - q).max() < 1e-4:
            q = new
            break
        q = 0.5 * q + 0.5 * new
    return logit_of(q, 1e-6)


def _factors(ev, target: torch.Tensor, bits: torch.Tensor) -> np.ndarray:
    """``P(φ(o) = G_o | s)`` (B, |O|) at rows ``bits`` (B, g) of the shared atoms (0/1 or
    fractional), the closed formulas at their most favourable value for each object (a score,
    not a probability, where the plan has closed formulas)."""
    c = ev.c
    b = bits.shape[0]
    if c:
        closed = ((torch.arange(2 ** c)[:, None] >> torch.arange(c)[None, :]) & 1).to(torch.float64)
        bits = torch.cat([bits.repeat_interleave(2 ** c, 0), closed.repeat(b, 1)], dim=1)
    with torch.no_grad():
        _, pos, neg = ev.rows(bits, with_prior=False)
    return torch.where(target[None, :], pos, neg).reshape(b, 2 ** c, -1).amax(dim=1).numpy()


def witness_proposal(t, iters: int = 12) -> Witness | None:
    """The witness component for target ``t`` (module docstring); None when no object needs a
    witness, more than :data:`MAX_WITNESSES` do or the scoring rows cost more than
    :data:`MAX_ELEMENTS`. Its base is the mean-field
    fit of ``P(s)`` times the factors of the objects that need *no* witness (exact where those
    factors are products over the atoms, as the unselected objects' of a positive ``∃`` are)."""
    p = t.problem
    ev = PlanEvaluator(t.plan, t.logits, t.rl, p.object_ids, p.classifiers, p.relations)
    g, c = ev.g, ev.c
    if not g or (2 * g + 1) * (2 ** c) * ev.per_row > MAX_ELEMENTS:
        return None
    eye = torch.eye(g, dtype=torch.float64)
    f = _factors(ev, t.target, torch.cat([torch.zeros(1, g, dtype=torch.float64), eye]))
    gain = np.clip(f[1:] - f[0][None, :], 0.0, None)                 # (g, |O|)
    need = np.flatnonzero((f[0] < NEED) & (gain.max(axis=0) > 0))
    if not need.size or need.size > MAX_WITNESSES:
        return None
    rest = np.setdiff1d(np.arange(f.shape[1]), need)
    q = t.prior().copy()
    base = t.lg
    for _ in range(iters):          # mean field of P(s) Π_{o not in need} P(φ(o) = G_o | s)
        qt = torch.as_tensor(q)[None, :].expand(g, g)
        hi = _factors(ev, t.target, torch.where(eye > 0, 1.0, qt))[:, rest]
        lo = _factors(ev, t.target, torch.where(eye > 0, 0.0, qt))[:, rest]
        with np.errstate(divide="ignore", invalid="ignore"):
            delta = (np.log(hi) - np.log(lo)).sum(axis=1)
        # no clip at ±50: 100 unselected objects push an atom's log-odds past -50, and a
        # clipped base makes the weights vary by e^13 (measured); ±700 keeps exp finite
        delta = np.where(np.isnan(delta), 0.0, np.clip(delta, -700, 700))
        base = np.clip(t.lg + delta, -700, 700)
        new = np.exp(log_sigmoid(base))
        if np.abs(new - q).max() < 1e-6:
            break
        q = 0.5 * q + 0.5 * new
    base = np.asarray(base, float)
    return Witness(base, need, gain[:, need].T.copy())
