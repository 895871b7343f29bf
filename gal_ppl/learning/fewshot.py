"""A proper M-step for the classifiers: refit to the evidence of the lessons, not one small step.

The paper's learner (Section 4.2, :class:`~gal_ppl.learning.OnlineEM`) takes one gradient step
per example on ``-E_q[log P(z|x) + log P(w|O)]``. For a word taught in three lessons that is
far too little for a fresh classifier on 64-dimensional features, and a larger step damages
the trained ones. Here the classifier group gets an exact M-step (Cappé & Moulines 2009;
Liang & Klein 2009: keep the evidence, re-solve the M-step):

1. **Evidence.** The last ``max_lessons`` lessons ``(x_l, O_l, G_l)`` are kept (their objects'
   features only, a few kB each). A lesson that falls out of the window is folded into each
   classifier's prior (assumed-density filtering: the prior becomes the Laplace posterior of
   prior × that lesson's soft labels), so the state is bounded however many lessons pass.
2. **E-step.** Under the current parameters, the strategy's posterior given ``G_l`` on every
   kept lesson: ``q_l(w[o, c] = 1) = P(w[o, c] = 1 | x_l, O_l, G_l)`` for every object of the
   lessons and every classifier the lesson's beam reads (an unselected object can be
   positive for one conjunct).
3. **M-step.** For each such classifier ``c``: the MAP of
   ``Σ_l Σ_o BCE(q_l(w[o,c]), σ(θ_c·x̃_o)) + ½ (θ_c − m_c)ᵀ P_c (θ_c − m_c)`` by Newton steps,
   and its Laplace posterior ``N(θ̂_c, H_c⁻¹)`` (:mod:`~gal_ppl.learning.laplace`). The prior:

   - a **new** classifier (one not yet trained: ``NEW0, NEW1, …``): the channel prior of the
     classifiers the bank already has on its channel (:func:`~.laplace.channel_prior`), with
     ``exclusivity > 0`` updated on those classifiers' exemplar objects as negatives
     (mutual exclusivity, :func:`~.laplace.exclusive_prior`); on a channel named in
     ``PRIOR_SHAPES`` as ``"whitened"`` (none by default) the weights' precision is instead the
     known classifiers' within-class covariance of their exemplars
     (:func:`~.laplace.whitened_prior`);
   - a **known** classifier: its own Laplace posterior when the M-step first met it,
     ``N(θ_c, (X̃ᵀ Λ_c X̃ + known_precision · I)⁻¹)`` with ``X`` the objects the model kept of
     its channel's training data (the known classifiers' exemplars and the channel's
     background; ``Λ_c = diag σ(1−σ)`` at ``θ_c``, :func:`~.laplace.laplace_at`) and the trust
     region ``known_precision · I`` on standardised features as its floor (``KNOWN_LAPLACE``
     off: the trust region alone). When the lessons say nothing about it (its ``q`` equals its
     own prediction, as for a classifier that no likely reading uses), the optimum stays at its
     weights; it moves only as far as the evidence outweighs what its training objects said.
     A lesson's object the model was trained on (``KNOWN_SEEN_ONCE``: one of its background's
     objects, :func:`trained_objects`) adds nothing to a known classifier's evidence: the
     bootstrap labelled it for every known attribute, so its label is already in that
     classifier's posterior, and one datum counts once. A scene the model never saw moves it.

The state (:class:`~gal_ppl.learning.lesson_state.FewShotState`: lessons, priors, posteriors)
is kept on the model object (:mod:`~gal_ppl.learning.lesson_state`). One lesson's rounds of this
M-step and the parser's are :func:`gal_ppl.learning.teaching.fewshot_lesson`; the logits'
uncertainty under its posteriors, for "ask me", is :mod:`~gal_ppl.learning.logit_uncertainty`.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

from gal_ppl.errors import GalError
from gal_ppl.inference import get_strategy
from gal_ppl.learning.generative import COLOUR_PARTS, background_evidence
from gal_ppl.learning.laplace import (
    GaussianPrior,
    LaplacePosterior,
    channel_prior,
    class_balanced,
    exclusive_prior,
    fit_empirical_bayes,
    fit_laplace,
    isotropic_prior,
    laplace_at,
    whitened_prior,
)
from gal_ppl.learning.lesson_state import FewShotState, LessonRecord, record_lesson, standardised_features, state_of
from gal_ppl.learning.meanings import reading_posteriors
from gal_ppl.perception.background import backgrounds

__all__ = [
    "ClassifierMStep",
    "FewShotState",
    "LessonRecord",
    "install_posterior",
    "record_lesson",
    "state_of",
    "trained_objects",
]

#: the default weight of mutual exclusivity in a new classifier's prior (ClassifierMStep)
EXCLUSIVITY = 10.0
#: the positives' share of a new classifier's likelihood (:func:`~.laplace.class_balanced`'s
#: ratio; 0: the plain soft-label likelihood). Chosen on the validation split only
#: (docs/experiments.md, 2026-12-22, fewshot)
POSITIVE_BALANCE = 0.5
#: whether a new classifier's refit sees the known exemplars as weighted negative data (True)
#: or only through the Gaussian approximation of exclusive_prior (False; the readings' evidence
#: of :mod:`~gal_ppl.learning.meanings` always uses that prior)
EXCLUSIVE_DATA = True
#: the shape of a new classifier's prior before exclusivity, per channel: "channel"
#: (channel_prior, the default for every channel) or "whitened" (whitened_prior from the known
#: classifiers' exemplars). Measured (docs/experiments.md, 2026-12-22): whitened colours 84.2%
#: against 81.7% on the validation split, but 74.2% against 75.8% on the held-out test scenes;
#: whitened shapes worse on validation (cube 72.5% against 85%, brick 42.5 against 62.5)
PRIOR_SHAPES: dict[str, str] = {}
#: a known classifier's prior in the refit: its Laplace posterior on the objects the model kept
#: of its channel's training data (``True``: ``N(θ, (X̃ᵀΛX̃ + known_precision·I)⁻¹)``, the known
#: classifiers' exemplars and the channel's background, :func:`~.laplace.laplace_at`) or the
#: trust region ``N(θ, I / known_precision)`` alone (``False``)
KNOWN_LAPLACE = True
#: per channel, the colour summary (:data:`gal_ppl.learning.generative.COLOUR_PARTS`) whose
#: features alone a new classifier there weighs (the rest fixed at 0; :func:`fit_on_columns`):
#: "abhue", the a*b* and hue histograms, leaves out the lightness histogram and the L*a*b*
#: means and spreads. Chosen on the validation split (docs/experiments.md, "(37), colour3")
REFIT_COLUMNS: dict[str, str] = {"color": "abhue"}
#: the precision of a weight :func:`fit_on_columns` holds at 0
FIXED_PRECISION = 1e8
#: whether a lesson's object the model was trained on (:func:`trained_objects`) is left out of a
#: known classifier's evidence (``True``: its label is already in that classifier's posterior;
#: ``False``: counted again). Chosen on validation scenes (docs/experiments.md, "(59), names7")
KNOWN_SEEN_ONCE = True
#: how near (Euclidean, raw features) a lesson's object must be to a background row to be it
SEEN_TOLERANCE = 1e-5


class ClassifierMStep:
    """The M-step of the classifier group (module docstring).

    ``strategy``: the E-step (an inference strategy object or name, ``"exact"`` by default);
    ``max_lessons``: the window of kept lessons; ``known_precision``: the trust region of a
    known classifier; ``prior_scale``: multiplies the channel prior's variances of a new
    classifier, and with ``empirical_bayes`` (default) a further factor is chosen per fit by
    the Laplace evidence (:func:`~.laplace.fit_empirical_bayes`); ``exclusivity``: the weight
    of each known classifier's exemplars as negatives in a new classifier's prior (0: none;
    :func:`~.laplace.exclusive_prior`; default the module's ``EXCLUSIVITY``, read when the
    M-step is made); ``new_prefix``: names of
    classifiers that start untrained; ``readings``: soft labels from the readings' posterior
    of :mod:`~gal_ppl.learning.meanings` (evidence and size principle) instead of the plain
    E-step; ``size_weight``: the size principle's weight there.

    ``refit(model)`` runs the E-step on every kept lesson and re-solves each touched
    classifier, writing the MAP into the bank's own weight tensors (in place, so Pyro's param
    store and any optimiser keep pointing at them). Returns ``{classifier: posterior}``.
    """

    def __init__(self, strategy: Any = "exact", max_lessons: int = 64, known_precision: float = 20.0,
                 prior_scale: float = 1.0, new_prefix: str = "NEW", max_iter: int = 50,
                 readings: bool = True, size_weight: float = 1.0, empirical_bayes: bool = True,
                 exclusivity: float | None = None, balance: float | None = None,
                 exclusive_data: bool | None = None):
        self.strategy = strategy
        self.exclusive_data = EXCLUSIVE_DATA if exclusive_data is None else bool(exclusive_data)
        self.balance = POSITIVE_BALANCE if balance is None else float(balance)
        self.exclusivity = EXCLUSIVITY if exclusivity is None else float(exclusivity)
        self.empirical_bayes = empirical_bayes
        self.readings = readings
        self.size_weight = size_weight
        self.max_lessons = max_lessons
        self.known_precision = known_precision
        self.prior_scale = prior_scale
        self.new_prefix = new_prefix
        self.max_iter = max_iter
        # channel -> (the records, their trained objects' standardised rows): _trained_rows
        self._trained_memo: dict[str, tuple[tuple[LessonRecord, ...], torch.Tensor]] = {}

    def _strategy(self):

        return get_strategy(self.strategy) if isinstance(self.strategy, str) else self.strategy

    def prior(self, model: Any, name: str, keep: bool = True) -> GaussianPrior:
        """The prior of classifier ``name`` (made, and with ``keep`` kept, the first time it is
        asked for)."""
        st = state_of(model)
        if name in st.priors:
            return st.priors[name]
        if not keep:
            return self._make_prior(model, name)
        st.priors[name] = self._make_prior(model, name)
        if self.is_new(model, name):
            st.new.add(name)
        return st.priors[name]

    def _exemplar_blocks(self, model: Any, name: str) -> list[torch.Tensor]:
        """The standardised exemplars of each known classifier of ``name``'s channel."""
        bank = model.bank
        ex = getattr(bank, "exemplars_", {})
        return [standardised_features(bank, bank.channel_of[name], ex[n]) for n in self._known_exemplars(model, name)]

    def base_prior(self, model: Any, name: str) -> GaussianPrior:
        """A new classifier's prior before mutual exclusivity: the channel prior of the known
        classifiers (or, per ``PRIOR_SHAPES``, the whitened one), made from them as they are when
        first asked for and kept (the known classifiers move in later refits)."""
        st = state_of(model)
        if name not in st.base_priors:
            st.base_priors[name] = self._base_prior(model, name)
        return st.base_priors[name]

    def _base_prior(self, model: Any, name: str) -> GaussianPrior:
        bank = model.bank
        ch = bank.channel_of[name]
        others = [n for n in bank.names if self.is_new(model, n)]
        prior = channel_prior(bank, ch, exclude=others, scale=self.prior_scale)
        if PRIOR_SHAPES.get(ch, "channel") == "whitened":
            prior = whitened_prior(prior, self._exemplar_blocks(model, name))
        return prior

    def _make_prior(self, model: Any, name: str) -> GaussianPrior:
        bank = model.bank
        if self.is_new(model, name):
            return exclusive_prior(self._base_prior(model, name), self._exemplar_blocks(model, name),
                                   self.exclusivity, max_iter=self.max_iter)
        theta = torch.cat([bank.weight[name].detach().to(torch.float64).reshape(-1),
                           bank.bias[name].detach().to(torch.float64).reshape(1)])
        region = isotropic_prior(theta.numel() - 1, 1.0 / float(self.known_precision), mean=theta)
        if not KNOWN_LAPLACE:
            return region
        return laplace_at(theta, self._kept_objects(model, name), region)

    def _kept_objects(self, model: Any, name: str) -> torch.Tensor:
        """The standardised objects the model kept of ``name``'s channel's training data: its
        known classifiers' exemplars and the channel's background, distinct rows."""
        bank = model.bank
        ch = bank.channel_of[name]
        parts = self._exemplar_blocks(model, name)
        bg = backgrounds(bank).get(ch)
        if bg is not None:
            parts.append(standardised_features(bank, ch, bg))
        if not parts:
            return torch.zeros(0, int(bank.dims_.get(ch, 0)), dtype=torch.float64)
        return torch.unique(torch.cat(parts), dim=0)

    def _known_exemplars(self, model: Any, name: str) -> list[str]:
        """The known classifiers of ``name``'s channel with exemplars (mutual exclusivity's)."""
        bank = model.bank
        ch, ex = bank.channel_of[name], getattr(bank, "exemplars_", {})
        d = bank.dims_.get(ch)
        return [n for n in bank.names if bank.channel_of[n] == ch and not self.is_new(model, n) and n in ex
                and ex[n].shape[-1] == d]

    def estep(self, model: Any, records: Sequence[LessonRecord]) -> dict[str, list[tuple[torch.Tensor, torch.Tensor]]]:
        """``{classifier: [(standardised features, q(w = 1)) per lesson]}`` under the current
        parameters. Lessons no reading explains (``P(G|x,O) = 0``) or with an empty beam add
        nothing; readings relating objects contribute their unary classifiers only."""
        strategy = self._strategy()
        out: dict[str, list[tuple[torch.Tensor, torch.Tensor]]] = {}
        if self.readings:
            return self.estep_readings(model, records, strategy)
        for rec in records:
            problem = model.problem(rec.sentence, rec.scene_stub(), target=list(rec.target),
                                    features=rec.features)
            if problem is None or not problem.classifiers:
                continue
            with torch.no_grad():
                q = strategy.posterior(problem.detach())
            if not q.consistent or not bool(torch.isfinite(q.w).all()):
                continue
            for k, c in enumerate(problem.classifiers):
                ch = model.bank.channel_of[c]
                if ch not in rec.features:
                    continue
                x = standardised_features(model.bank, ch, rec.features[ch])
                out.setdefault(c, []).append((x, q.w[:, k].detach().to(torch.float64).clamp(0, 1)))
        return out

    def is_new(self, model: Any, name: str) -> bool:
        """Whether ``name`` is still being learned (a ``NEW*`` classifier)."""
        return name.startswith(self.new_prefix)

    def reading_posteriors(self, model: Any, records: Sequence[LessonRecord] | None = None):
        """:func:`gal_ppl.learning.meanings.reading_posteriors` on the kept lessons."""
        st = state_of(model)
        return reading_posteriors(model, st.lessons if records is None else records, self._strategy(),
                                  lambda c: self.prior(model, c), lambda c: self.is_new(model, c),
                                  set(st.words), size_weight=self.size_weight,
                                  warm_of=lambda f, c: st.warm_starts.setdefault(f"{f}\t{c}", {}))

    def estep_readings(self, model: Any, records: Sequence[LessonRecord], strategy: Any, lessons: Any = None):
        """Soft labels ``q_l(w_oc) = Σ_z q_l(z) E[w_oc | z, G_l]``, ``q_l(z)`` the readings'
        posterior of :mod:`~gal_ppl.learning.meanings` (evidence and size principle), or of
        the given ``lessons`` (:meth:`reading_posteriors`' first result)."""
        if lessons is None:
            lessons, _ = self.reading_posteriors(model, records)
        out: dict[str, list[tuple[torch.Tensor, torch.Tensor]]] = {}
        for les in lessons:
            ok = [i for i, w in enumerate(les.w_given_z) if w is not None and float(les.q[i]) > 0]
            if not ok:
                continue
            w = (sum((float(les.q[i]) * les.w_given_z[i] for i in ok), torch.zeros(()))
                 / sum(float(les.q[i]) for i in ok))
            for k, c in enumerate(les.problem.classifiers):
                ch = model.bank.channel_of[c]
                if ch not in les.record.features:
                    continue
                x = standardised_features(model.bank, ch, les.record.features[ch])
                out.setdefault(c, []).append((x, w[:, k].clamp(0, 1)))
        return out

    def evidence_weights(self, model: Any, name: str, x: torch.Tensor,
                         records: Sequence[LessonRecord] | None = None) -> torch.Tensor:
        """The weight of each row of ``x`` (standardised objects of ``name``'s channel from the
        kept lessons, or ``records``) in ``name``'s refit: 1, and 0 for a known classifier's row
        of an object the model was trained on (``KNOWN_SEEN_ONCE``, :func:`trained_objects`)."""
        w = torch.ones(len(x), dtype=torch.float64)
        if not KNOWN_SEEN_ONCE or self.is_new(model, name) or not len(x):
            return w
        seen = self._trained_rows(model, model.bank.channel_of[name],
                                  state_of(model).lessons if records is None else records)
        if len(seen):
            d = torch.cdist(x.to(torch.float64), seen).min(1).values
            w[d <= 1e-9 * (1.0 + x.abs().amax(1))] = 0.0
        return w

    def _trained_rows(self, model: Any, channel: str, records: Sequence[LessonRecord]) -> torch.Tensor:
        """The standardised rows of ``channel`` of the ``records``' objects the model was trained
        on, remembered for the same records (the M-step's calls of one lesson share them)."""
        memo = self._trained_memo
        got = memo.get(channel)
        if got is not None and len(got[0]) == len(records) and all(a is b for a, b in zip(got[0], records)):
            return got[1]
        bank = model.bank
        parts = [standardised_features(bank, channel, r.features[channel])[trained_objects(bank, r)]
                 for r in records if channel in r.features]
        rows = torch.cat(parts) if parts else torch.zeros(0, int(bank.dims_.get(channel, 0)), dtype=torch.float64)
        memo[channel] = (tuple(records), rows)
        return rows

    def fold(self, model: Any) -> None:
        """Fold the lessons beyond the window into the priors (assumed-density filtering)."""
        st = state_of(model)
        while len(st.lessons) > self.max_lessons:
            old = st.lessons.pop(0)
            for c, parts in self.estep(model, [old]).items():
                x, y = parts[0]
                seen = self.evidence_weights(model, c, x, [old])
                st.priors[c] = fit_laplace(x, y, self.prior(model, c), weights=seen, max_iter=self.max_iter).as_prior()
            st.folded += 1

    def refit(self, model: Any, names: Sequence[str] | None = None, evidence: Any = None
              ) -> dict[str, LaplacePosterior]:
        """E-step on the kept lessons (or the given ``evidence``, :meth:`estep`'s result),
        then the MAP and Laplace posterior of every classifier they touch (or of ``names``
        only), written into the bank."""
        st = state_of(model)
        self.fold(model)
        if evidence is None:
            evidence = self.estep(model, st.lessons)
        bank = model.bank
        done = {}
        for c, parts in evidence.items():
            if names is not None and c not in names:
                continue
            if c not in bank.weight:
                continue
            prior = self.prior(model, c)
            x = torch.cat([p[0] for p in parts])
            y = torch.cat([p[1] for p in parts])
            w = self.evidence_weights(model, c, x)
            y0 = y
            blocks = self._exemplar_blocks(model, c) if c in st.new and self.exclusive_data else []
            as_data = bool(blocks) and self.exclusivity > 0 and not st.folded
            if as_data:
                # mutual exclusivity as the data it stands for (exclusive_prior's pseudo-negatives),
                # not as its Gaussian approximation: the fit sees each known exemplar
                prior = self.base_prior(model, c)
                x = torch.cat([x, *blocks])
                y = torch.cat([y, torch.zeros(sum(len(b) for b in blocks), dtype=y.dtype)])
                w = torch.cat([w, *[torch.full((len(b),), self.exclusivity / len(b), dtype=y.dtype) for b in blocks]])
            if c in st.new and blocks:
                # the size principle in feature space: the model's unlabelled objects, labelled by
                # a mixture with the new word's tight class (gal_ppl.learning.generative)
                more = background_evidence(model, bank.channel_of[c], x[:len(y0)], y0, blocks,
                                           names=self._known_exemplars(model, c))
                if more is not None:
                    x, y, w = torch.cat([x, more[0]]), torch.cat([y, more[1]]), torch.cat([w, more[2]])
            s = w
            if c in st.new and self.balance > 0:
                # the pointed-at objects' count, not Σ q: a reading that leaves c out keeps c weak;
                # the exclusivity pseudo-negatives count among the negatives, as data or in the prior
                pointed = sum(len(rec.target) for rec in st.lessons)
                extra = 0.0 if as_data else self.exclusivity * len(self._known_exemplars(model, c))
                x, y, s = class_balanced(x, y, self.balance, positives=pointed, extra_negative=extra, weights=w)
            cols = refit_columns(bank, bank.channel_of[c]) if c in st.new else None
            if c in st.new and self.empirical_bayes and cols is not None:
                post = fit_on_columns(x, y, prior, cols, weights=s, max_iter=self.max_iter,
                                      warm=st.warm_starts.setdefault(f"{c}\tcolumns", {}))
            elif c in st.new and self.empirical_bayes:
                post, _, _, _ = fit_empirical_bayes(x, y, prior, weights=s, max_iter=self.max_iter,
                                                    warm=st.warm_starts.setdefault(c, {}))
            else:
                init = st.posteriors[c].mean if c in st.posteriors else None
                post = fit_laplace(x, y, prior, weights=s, init=init, max_iter=self.max_iter)
            install_posterior(bank, c, post)
            st.posteriors[c] = post
            done[c] = post
        return done


def trained_objects(bank: Any, record: LessonRecord) -> torch.Tensor:
    """Which objects of a kept lesson the model was trained on (a bool per object): those whose
    raw features on a channel with a background (:func:`gal_ppl.perception.background.backgrounds`,
    the objects of the model's bootstrap scenes, each labelled there for every known attribute)
    are one of its rows, within ``SEEN_TOLERANCE``. A background subsampled to its cap misses some."""
    seen = torch.zeros(len(record.object_ids), dtype=torch.bool)
    for ch, bg in backgrounds(bank).items():
        x = record.features.get(ch)
        if x is None or not len(bg) or x.ndim != 2 or x.shape[-1] != bg.shape[-1] or len(x) != len(seen):
            continue
        seen |= torch.cdist(x.to(torch.float64), bg.to(torch.float64)).min(1).values <= SEEN_TOLERANCE
    return seen


def refit_columns(bank: Any, channel: str) -> list[int] | None:
    """The features a new classifier of ``channel`` may weigh (``REFIT_COLUMNS``: those of a
    colour summary of :data:`gal_ppl.learning.generative.COLOUR_PARTS`, on a channel of the 64
    colour features), ``None`` where it weighs them all."""
    part = REFIT_COLUMNS.get(channel)
    if part is None or int(bank.dims_.get(channel, 0)) != 64:
        return None
    return [i for lo, hi in COLOUR_PARTS[part] for i in range(lo, hi)]


def fit_on_columns(x: torch.Tensor, y: torch.Tensor, prior: GaussianPrior, cols: Sequence[int],
                   weights: Any = None, max_iter: int = 50, warm: Any = None) -> LaplacePosterior:
    """The empirical-Bayes Laplace fit (:func:`~.laplace.fit_empirical_bayes`) of a classifier
    whose weights outside ``cols`` are 0: the fit on those features under ``prior``'s rows and
    columns of them and the bias (its conditional at 0 elsewhere), returned over every feature,
    the fixed weights with precision ``FIXED_PRECISION`` (so ``N(θ̂, H⁻¹)`` gives them no
    spread)."""
    d = prior.dim
    idx = [int(i) for i in cols]
    if not idx or len(set(idx)) != len(idx) or min(idx) < 0 or max(idx) >= d - 1:
        raise GalError(f"fit_on_columns: distinct columns among the {d - 1} features, got {list(cols)}")
    keep = torch.tensor(idx + [d - 1])
    sub = GaussianPrior(prior.mean[keep], prior.precision[keep][:, keep])
    post, _, _, _ = fit_empirical_bayes(x[:, keep[:-1]], y, sub, weights=weights, max_iter=max_iter, warm=warm)
    mean = torch.zeros(d, dtype=torch.float64)
    mean[keep] = post.mean
    precision = torch.eye(d, dtype=torch.float64) * FIXED_PRECISION
    precision[keep[:, None], keep[None, :]] = post.precision
    return LaplacePosterior(mean, precision, post.iterations, post.grad_norm)


def install_posterior(bank: Any, c: str, post: Any) -> None:
    """Write a refitted classifier's posterior mean into the bank (in place, so the param store's
    rows see it); :class:`GalError` naming ``c`` when the fit did not converge."""
    if not bool(torch.isfinite(post.mean).all()):
        raise GalError(f"the M-step of classifier {c!r} did not converge (non-finite weights)")
    with torch.no_grad():
        bank.weight[c].copy_(post.weight.to(bank.weight[c].dtype))
        bank.bias[c].copy_(post.bias.to(bank.bias[c].dtype))
