"""The new words' lexeme weights refitted on the cached beams of RefitSGD's EM rounds.

:class:`~gal_ppl.learning.refit_mstep.RefitSGD`'s rounds of batch EM at a refit pass's end
refit the new classifiers; with ``lexeme_l2`` set they also refit ``θ_S``, the parser's
weights of the new words' lexemes and their lexeme-template items (the entries GENLEX added,
:meth:`~gal_ppl.ccg.parser_lexicon.ParserLexicon.lexeme_feature_indices`), from the **same**
E-step. The complete-data log-likelihood of a lesson is ``log P(z | x; θ) + log P(w | x; β) +
log P(G | z, w)``, so the M-step separates: the classifiers' part is RefitSGD's refit on the
``w`` marginals, and ``θ_S``'s is the maximum of

    Q(θ_S) = Σ_l Σ_i q_l(i) log P(z_i | x_l; θ_S, θ_rest) − (l2 / 2) ‖θ_S‖²

over the round's lessons ``l`` and the forms ``z_i`` of each lesson's beam, ``q_l(i) =
P(z_i | x_l, O_l, G_l)`` the E-step's posterior over the forms, read as the gradient of ``Σ_l
log P(G_l | x_l, O_l)`` with respect to the beam's log-priors (``log P(G) = logsumexp_i
(log P(z_i | x) + log P(G | z_i))``, whose derivative in ``log P(z_i | x)`` is ``q(i)``: no
hand-derived gradient, autograd's backward pass). ``P(z_i | x; θ)`` is the log-linear parse
distribution over the beam's derivations (Kwiatkowski et al. 2011, eq. 1), so ``Q`` is concave
when every form of a beam has one derivation (smooth otherwise); the prior mean 0 is where a
new lexeme starts, and the rest of θ is fixed. Maximised by L-BFGS with a strong-Wolfe line
search (``torch.optim.LBFGS``, :mod:`gal_ppl.eager_optim`'s, float64), at most ``max_iter``
iterations from the current ``θ_S``: each iteration raises ``Q`` (generalised EM).

What is rescored, and when the beam is rebuilt: the rounds' first E-step parses the pass's
lessons at the pass's θ (``BatchedProgram.kept_batches`` keeps each minibatch's parse arrays);
:class:`BeamLexemes` keeps, per derivation of those beams, its score without the ``S``
entries and its ``S`` features, so a round recomputes every kept form's log-prior from the
``θ_S`` now by one ``index_add`` and two segment log-sum-exps (only the entries of ``S`` the
beams use are variables). The beams themselves (which forms the chart's pruning keeps) are
those of the pass's θ: a form that the moved ``θ_S`` would bring into a beam is not scored
until the next parse, the next pass's first update, which parses every lesson afresh.

With RefitSGD's ``lexicon_prox = λ`` the variables are every entry of θ the beams use (the
whole lexicon: the supervised words' lexemes, the template items, the new words'), and the
penalty is ``(λ / 2) ‖θ − θ⁰‖²``, ``θ⁰`` the weights at the refit's start: a proximal EM step
(the M-step of every group done to its optimum over the kept evidence, Neal & Hinton 1998,
rather than one SGD step), the rest of the objective the same.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from gal_ppl.ccg.parse_batch import ParseBatch
from gal_ppl.eager_optim import LBFGS
from gal_ppl.learning.laplace import DT
from gal_ppl.learning.lexeme_mstep import segment_logsumexp

__all__ = ["BeamLexemes"]


class BeamLexemes:
    """The kept minibatches' beams as one tensor program in ``θ_S`` (module docstring).

    ``weights``: the parser's weights (read, not changed); ``index``: ``S``, the new words'
    feature indices; ``kept``: ``BatchedProgram.kept_batches``' entries ``(rows, channels,
    counts, M, ProblemBatch, parses)``. :attr:`index` is the entries of ``S`` the beams use,
    :attr:`theta` their values (the variables), :attr:`q` the forms' posterior once set.
    ``ok`` is False when a minibatch's parses carry no derivation arrays (a parser without
    ``parse_many``: nothing is refitted). :attr:`mean` is the ridge's centre ``m`` (``Q``'s
    penalty is ``(l2 / 2) ‖θ − m‖²``): 0, where a new lexeme starts; with ``prox`` the weights
    as given (a proximal step, for ``index`` covering the supervised lexicon too, whose weights
    a ridge toward 0 would erase)."""

    def __init__(self, weights: torch.Tensor, index: torch.Tensor, kept: list, prox: bool = False):
        w = weights.detach().to(DT)
        in_s = torch.zeros(w.shape[0], dtype=torch.bool)
        in_s[index] = True
        self.ok = all(isinstance(k[5], ParseBatch) for k in kept) and bool(kept)
        self.n_forms = self.n_lessons = 0
        self.index = torch.zeros(0, dtype=torch.int64)
        self.theta = w[self.index]
        self.mean = torch.zeros_like(self.theta)
        self.q: torch.Tensor | None = None
        if not self.ok:
            return
        rows, cols, form_of, lesson_of, self.real = [], [], [], [], []
        d0 = f0 = l0 = 0
        for entry in kept:
            positions = [r[0] for r in entry[0]]
            nf, counts, lens, feats = entry[5].index(positions)
            n = entry[4].log_prior.shape[1]
            rows.append(np.repeat(np.arange(int(counts.sum())), lens) + d0)
            cols.append(feats)
            form_of.append(np.repeat(np.arange(len(counts)), counts) + f0)
            lesson_of.append(np.repeat(np.arange(len(nf)), nf) + l0)
            self.real.append(torch.from_numpy(np.arange(n)[None, :] < nf[:, None]))
            d0, f0, l0 = d0 + int(counts.sum()), f0 + len(counts), l0 + len(nf)
        self.n_forms, self.n_lessons = f0, l0
        r, c = torch.from_numpy(np.concatenate(rows)), torch.from_numpy(np.concatenate(cols))
        s = in_s[c]
        self.index = torch.unique(c[s])
        self.theta = w[self.index].clone()
        self.mean = self.theta.clone() if prox else torch.zeros_like(self.theta)
        var = torch.full((w.shape[0],), -1, dtype=torch.int64)
        var[self.index] = torch.arange(len(self.index))
        self.base = torch.zeros(d0, dtype=DT).index_add(0, r[~s], w[c[~s]])
        self.rows_s, self.cols_s = r[s], var[c[s]]
        self.form_of = torch.from_numpy(np.concatenate(form_of))
        self.lesson_of_form = torch.from_numpy(np.concatenate(lesson_of))

    def _flat(self, theta: torch.Tensor) -> torch.Tensor:
        """``log P(z_i | x)`` of every kept form (forms numbered lesson by lesson), at ``θ_S = theta``."""
        scores = self.base.index_add(0, self.rows_s, theta[self.cols_s])
        lse_f = segment_logsumexp(scores, self.form_of, self.n_forms)
        lse_l = segment_logsumexp(lse_f, self.lesson_of_form, self.n_lessons)
        return lse_f - lse_l[self.lesson_of_form]

    def log_priors(self) -> list[torch.Tensor]:
        """Each kept minibatch's ``(B, N)`` log-priors at :attr:`theta`, ``-inf`` on padded forms
        (the values of ``BatchedProgram._log_prior`` at those weights)."""
        flat = self._flat(self.theta).detach()
        out, f0 = [], 0
        for real in self.real:
            k = int(real.sum())
            out.append(torch.full(real.shape, -math.inf, dtype=DT).masked_scatter(real, flat[f0:f0 + k]))
            f0 += k
        return out

    def set_posterior(self, q: list[torch.Tensor]) -> None:
        """The E-step's ``(B, N)`` posteriors over each kept minibatch's forms (in ``kept``'s order)."""
        self.q = torch.cat([qk.detach().to(DT)[real] for qk, real in zip(q, self.real, strict=True)])

    def value(self, theta: torch.Tensor, l2: float) -> torch.Tensor:
        """``Q(θ_S)`` of the module docstring at ``θ_S = theta`` (differentiable)."""
        if self.q is None:
            raise RuntimeError("BeamLexemes.value before set_posterior")
        d = theta - self.mean
        return (self.q * self._flat(theta)).sum() - 0.5 * l2 * (d @ d)

    def fit(self, l2: float, max_iter: int) -> torch.Tensor:
        """:attr:`theta` moved by at most ``max_iter`` L-BFGS iterations up ``Q`` (and returned)."""
        if not len(self.index):
            return self.theta
        theta = self.theta.clone().requires_grad_(True)
        opt = LBFGS([theta], lr=1.0, max_iter=int(max_iter), tolerance_grad=1e-9,
                                tolerance_change=1e-12, history_size=10, line_search_fn="strong_wolfe")

        def closure() -> torch.Tensor:
            opt.zero_grad()
            loss = -self.value(theta, l2)
            loss.backward()
            return loss

        opt.step(closure)
        new = theta.detach()
        if bool(torch.isfinite(new).all()):
            self.theta = new
        return self.theta

    def penalty(self, l2: float) -> float:
        """``(l2 / 2) ‖θ_S − m‖²`` at :attr:`theta` (the prior's part of the MAP-EM objective)."""
        d = self.theta - self.mean
        return 0.5 * l2 * float(d @ d)
