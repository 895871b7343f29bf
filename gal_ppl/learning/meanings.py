"""Which reading of a taught word the lessons support: the evidence and the size principle.

The paper's pointing likelihood ``P(G | z, w)`` is deterministic (a lesson points at every
object the description fits) and is kept as it is. What it leaves open is the choice among
readings that explain the pointing equally well: after lessons whose pointed-at objects are
all blue spheres, "glorp" may mean a new colour (a fresh classifier ``NEW0``) or "sphere". The
Bayesian word learner (Xu & Tenenbaum 2007) prefers the reading with the larger *evidence*,
integrating the classifiers' parameters out, and, among equally good ones, the *tighter* one
(the size principle). Over the kept lessons ``L = {(x_l, O_l, G_l)}`` the score of a reading
``z`` (a logical form of the lessons' beams) is::

    log S(z) = Σ_l log P(G_l | z, θ̂_z)                                   (fit)
             + Σ_{c ∈ new(z)} [ −½ (θ̂_zc − m_c)ᵀ P_c (θ̂_zc − m_c) − ½ log det(P_c⁻¹ H_zc) ]   (Occam)
             + γ · Σ_l Σ_{o ∈ G_l} log( P(o ∈ z(w)) / |h_z| )               (size)

- ``θ̂_z``: the classifiers' weights, with each *new* classifier ``c`` of ``z`` (one still
  being learned) refitted to the labels ``z`` implies, ``E[w_oc | z, G_l]`` (``[o ∈ G_l]``
  for ``λx.color(x, c)``), by the Laplace M-step of :mod:`~gal_ppl.learning.laplace` under
  its prior ``N(m_c, P_c⁻¹)``; ``H_zc`` is that fit's Hessian. For a one-classifier reading
  the first two lines are exactly the Laplace evidence ``log ∫ Π_l P(G_l | z, θ) p(θ) dθ``
  (PRML eq. 4.137): a reading that needs a fresh classifier pays for what it learns, one
  that a trained classifier already explains does not. The prior's scale ``s`` of a new
  classifier (the empirical-Bayes grid of :func:`~gal_ppl.learning.laplace.fit_empirical_bayes`)
  is maximised (type-II ML: ``θ̂_zc``, ``P_c`` and ``H_zc`` are those of the best scale); with
  :data:`INTEGRATE_SCALE` it is integrated out of the reading's evidence instead, the Occam
  line adding ``log (1/|S|) Σ_s Z_s − max_s log Z_s`` (:func:`scale_integrated_fit`; ``−log |S|``
  at most), the price of the one quantity a new classifier's reading fits and a known one's
  does not (not the default: it moved no validation figure up);
- ``|h_z|``: the reading's extension size, the mean over the lessons' objects of
  ``P(o ∈ z(w))`` (``Π_{c ∈ z} σ(θ_c·x̃_o)`` for a conjunction of attributes), and ``n⁺`` the
  number of pointed-at objects: the size principle ``P(X | h) = Π_i [x_i ∈ h] / |h|``
  (Xu & Tenenbaum's ``|h|^{-n}`` for a hypothesis that contains the examples) with the
  indicator softened to ``P(o ∈ z(w))``, favouring tighter extensions, weighted by ``γ``
  (``size_weight``); readings of other shapes (negations, relations) get no size term. The
  indicator matters: without it a reading whose extension is tiny because it leaves the
  pointed-at objects *out* (``sphere`` for lessons pointing at bricks) would gain
  ``−n⁺ log |h|`` for being tight, more than its poor fit costs (measured: brick taught in
  5 lessons went to "sphere" in a validation draw).

The posterior over the readings of lesson ``l`` is ``q_l(z) ∝ P₀(z | x_l) S(z)``, ``P₀`` the
parser's distribution with the taught words' lexeme weights at their initial 0 (so the
lessons are not counted twice through what the parser has learned from them).
:func:`reading_posteriors` returns it; the classifier M-step
(:class:`~gal_ppl.learning.fewshot.ClassifierMStep`) uses it for the soft labels
``q_l(w_oc) = Σ_z q_l(z) E[w_oc | z, G_l]``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import torch

from gal_ppl.grounding import GroundingProblem
from gal_ppl.inference.base import check_log_likelihood
from gal_ppl.learning.laplace import SCALES, fit_empirical_bayes, logdet_spd
from gal_ppl.learning.lesson_state import standardised_features
from gal_ppl.logic import And, classifiers_of, is_attribute_atom

__all__ = [
    "INTEGRATE_SCALE",
    "LessonReadings",
    "Reading",
    "conjunction_posterior",
    "conjunctive_classifiers",
    "fit_parser_to_readings",
    "prior_log_probs",
    "reading_posteriors",
    "scale_integrated_fit",
    "taught_features",
]


#: a new classifier's prior scale in a reading's score: maximised (type-II ML alone, False,
#: the default) or integrated out over the grid (:func:`scale_integrated_fit`); measured on
#: validation it changed no selection of a new colour and cost a new name 0.2 points
INTEGRATE_SCALE = False


@dataclass
class Reading:
    """The score of one reading (logical form) over the kept lessons (module docstring)."""

    form: str
    fit: float = 0.0            # Σ_l log P(G_l | z, θ̂_z)
    occam: float = 0.0          # the new classifiers' Occam factors
    size: float | None = None   # |h_z|, or None when not a conjunction of attributes
    positives: int = 0
    lessons: int = 0
    score: float = 0.0          # log S(z)
    refit: dict[str, Any] = field(default_factory=dict)   # new classifier -> its Laplace fit under z


@dataclass
class LessonReadings:
    """For one kept lesson: its problem, ``q(z)`` over its beam and ``E[w | z, G]`` per form."""

    record: Any
    problem: Any
    forms: list[str]
    parse: Any                           # the beam of the readings (parsed under P₀)
    q: torch.Tensor                      # (N,)
    log_prior0: torch.Tensor             # (N,) log P₀(z | x)
    w_given_z: list[torch.Tensor | None]  # per form (|O|, K), None when P(G | z) = 0


def conjunctive_classifiers(z: Any) -> list[str] | None:
    """The attribute classifiers of ``z`` when it is ``λx. c₁(x) ∧ … ∧ c_k(x)`` (positive unary
    atoms only), else None."""

    body = z.body if hasattr(z, "body") else z
    parts = body.args if isinstance(body, And) else (body,)
    out = []
    for a in parts:
        if not is_attribute_atom(a):
            return None
        consts = [arg.name for arg in a.args if hasattr(arg, "name") and not hasattr(arg, "body")
                  and type(arg).__name__ == "Const"]
        if len(consts) != 1:
            return None
        out.append(consts[0])
    return out


def _prior_weights(model: Any, words: set[str]) -> torch.Tensor:
    """The parser's weights with every lexeme of a word in ``words`` (and its lexeme-template
    items) at 0, the value a new lexeme starts from."""
    w = model.parser.weights.detach().clone()
    idx = taught_features(model, words) if words else []
    if idx:
        w[torch.tensor(idx)] = 0.0
    return w


@contextmanager
def _parser_weights(parser: Any, w: torch.Tensor, span_beam: Any = "keep"):
    """Parse under the weights ``w`` (and ``span_beam``, unless ``"keep"``); the parser's own
    weight tensor (the same object, which Pyro's param store holds) is back afterwards."""
    own, own_span = parser.features.weights, getattr(parser, "span_beam", None)
    parser.features.weights = w
    if span_beam != "keep":
        parser.span_beam = span_beam
    try:
        yield
    finally:
        parser.features.weights = own
        if span_beam != "keep":
            parser.span_beam = own_span


def prior_log_probs(model: Any, parse: Any, words: set[str]) -> torch.Tensor:
    """``log P₀(z | x)`` over ``parse``'s beam (:func:`_prior_weights`)."""
    with torch.no_grad():
        return parse.log_probs(_prior_weights(model, words)).detach().to(torch.float64)


def _single(problem: Any, i: int, logits: torch.Tensor | None = None) -> Any:

    return GroundingProblem([problem.logical_forms[i]], torch.zeros(1, dtype=problem.log_prior.dtype),
                            list(problem.classifiers), problem.logits.detach() if logits is None else logits,
                            list(problem.object_ids), problem.target, dict(problem.info),
                            list(problem.relations), problem.relation_logits)


def reading_posteriors(model: Any, records: Sequence[Any], strategy: Any, prior_of: Any,
                       is_new: Any, words: set[str], size_weight: float = 1.0, max_iter: int = 30,
                       warm_of: Any = None) -> tuple[list[LessonReadings], dict[str, Reading]]:
    """``q_l(z)`` for every kept lesson and the :class:`Reading` scores (module docstring).

    ``records``: :class:`~gal_ppl.learning.lesson_state.LessonRecord`; ``strategy``: the exact
    E-step (``posterior(problem)``); ``prior_of(name)``: a new classifier's Gaussian prior;
    ``is_new(name)``: whether a classifier is still being learned; ``words``: the taught words;
    ``warm_of(form, name)``: where a reading's refit of a new classifier starts
    (:func:`~gal_ppl.learning.laplace.fit_empirical_bayes`'s ``warm``, kept between calls; the
    same optima, fewer Newton steps), ``None``: at the prior mean.

    With the exact strategy a conjunction's posterior is taken in closed form
    (:func:`conjunction_posterior`), and the scores take no posterior that the first pass has: a reading
    with no new classifier to refit keeps its first posterior's ``log P(G | z, θ)`` (its logits
    are the same), one with refits is scored by ``strategy.log_likelihood`` (no backward pass
    for ``w``); the lessons of one sentence share its beam under ``P₀``. The same values as
    one posterior at a time (``tests/test_meanings_scores.py``).
    """

    bank = model.bank
    lessons: list[LessonReadings] = []
    readings: dict[str, Reading] = {}
    per_form: dict[str, list[tuple[int, int]]] = {}
    # the exact strategy's log P(G | z, θ) is a function of its inputs alone: a reading with no
    # new classifier to refit is scored with the first pass's value (its logits are the same),
    # and one with refits by log_likelihood (no backward pass for w marginals nobody reads)
    exact = getattr(strategy, "name", None) == "exact" and hasattr(strategy, "log_likelihood")
    first: dict[tuple[int, int], float] = {}
    parses: dict[str, tuple[Any, Any]] = {}   # sentence -> its beam under P₀ and log P₀ (one model here)
    for rec in records:
        # the readings are the beam under P₀ (every span keeping the whole beam: under P₀ the
        # taught word's lexemes tie, and a narrower span beam would drop some at random): a
        # reading the lessons so far made unlikely stays in it, so later evidence can bring it back
        if rec.sentence not in parses:
            beam = max(int(model.beam), 2 * int(model.parser.span_beam or 0))
            with _parser_weights(model.parser, _prior_weights(model, words), span_beam=None):
                parse = model.parser.parse(rec.sentence, beam=beam)
            parses[rec.sentence] = (parse, prior_log_probs(model, parse, words) if list(parse.logical_forms) else None)
        parse, log_prior0 = parses[rec.sentence]
        if not list(parse.logical_forms):
            continue
        problem = model.problem(rec.sentence, rec.scene_stub(), target=list(rec.target), features=rec.features,
                                parse=parse)
        problem = problem.detach()
        forms = [str(z) for z in problem.logical_forms]
        w_given: list[torch.Tensor | None] = []
        for i, f in enumerate(forms):
            got = conjunction_posterior(problem, i) if exact else None
            if got is None:
                with torch.no_grad():
                    post = strategy.posterior(_single(problem, i))
                got = (post.w.detach().to(torch.float64) if post.consistent else None,
                       float(post.log_likelihood) if post.consistent else -math.inf)
            w_given.append(got[0])
            first[(len(lessons), i)] = got[1]
            per_form.setdefault(f, []).append((len(lessons), i))
        lessons.append(LessonReadings(rec, problem, forms, parse, torch.zeros(len(forms), dtype=torch.float64),
                                      log_prior0.clone(), w_given))
    for f, where in per_form.items():
        r = Reading(form=f, lessons=len(where))
        l0, i0 = where[0]
        z = lessons[l0].problem.logical_forms[i0]
        cols = lessons[l0].problem.classifiers
        new = [c for c in dict.fromkeys(_classifiers_of(z)) if c in cols and is_new(c) and c in bank.weight]
        # refit each new classifier of z to the labels z implies (one EM step for conjunctions)
        for c in new:
            xs, ys = [], []
            for li, i in where:
                les = lessons[li]
                wz = les.w_given_z[i]
                if wz is None:
                    continue
                ch = bank.channel_of[c]
                xs.append(standardised_features(bank, ch, les.record.features[ch]))
                ys.append(wz[:, les.problem.classifiers.index(c)].clamp(0, 1))
            if not xs:
                continue
            x, y = torch.cat(xs), torch.cat(ys)
            post, prior, hyper = scale_integrated_fit(x, y, prior_of(c), max_iter=max_iter,
                                                      warm=None if warm_of is None else warm_of(f, c))
            r.refit[c] = post
            d = post.mean - prior.mean
            r.occam += float(-0.5 * d @ (prior.precision @ d)) - 0.5 * (logdet_spd(post.precision)
                                                                      - logdet_spd(prior.precision)) + hyper
        conj = conjunctive_classifiers(z)
        sizes, n_obj, in_h = 0.0, 0, 0.0
        for li, i in where:
            les = lessons[li]
            logits = les.problem.logits.detach().clone().to(torch.float64)
            for c, fit in r.refit.items():
                theta = fit.mean
                k = les.problem.classifiers.index(c)
                ch = bank.channel_of[c]
                x = standardised_features(bank, ch, les.record.features[ch])
                logits[:, k] = x @ theta[:-1] + theta[-1]
            ll = first[(li, i)] if exact and not r.refit else _log_likelihood(
                strategy, _single(les.problem, i, logits.to(les.problem.logits.dtype)), exact)
            r.fit += ll
            r.positives += int(les.problem.target.sum()) if les.problem.target is not None else 0
            if conj is not None:
                ks = [les.problem.classifiers.index(c) for c in conj if c in les.problem.classifiers]
                if len(ks) == len(conj):
                    member = torch.sigmoid(logits[:, ks]).prod(1)
                    sizes += float(member.sum())
                    n_obj += logits.shape[0]
                    if les.problem.target is not None:
                        pos = member[les.problem.target.bool()]
                        in_h += float(torch.log(pos.clamp_min(1e-12)).sum())
        if conj is not None and n_obj:
            r.size = max(sizes / n_obj, 1e-12)
        # Σ_{i ∈ G} log P(o_i ∈ h) − n⁺ log|h|: the size principle's [x ∈ h] / |h| per example,
        # so a tight extension that leaves out the pointed-at objects gains nothing from it
        size_term = float(size_weight) * (in_h - r.positives * math.log(r.size)) if r.size is not None else 0.0
        r.score = r.fit + r.occam + size_term
        readings[f] = r
    for les in lessons:
        s = torch.tensor([readings[f].score for f in les.forms], dtype=torch.float64)
        logq = les.log_prior0 + s
        if torch.isfinite(logq).any():
            les.q = torch.softmax(torch.nan_to_num(logq, nan=-math.inf), 0)
    return lessons, readings


def scale_integrated_fit(x: torch.Tensor, y: torch.Tensor, prior: Any, max_iter: int = 30, warm: Any = None,
                         scales: Sequence[float] = SCALES, integrate: bool | None = None) -> tuple[Any, Any, float]:
    """A new classifier's Laplace fit for a reading's score, with its prior scale ``s``
    integrated out: ``(the fit and prior of the best scale, log Σ_s Z_s / |scales| − max_s log Z_s)``.

    :func:`~gal_ppl.learning.laplace.fit_empirical_bayes` picks the scale of the largest
    evidence ``Z_s`` (type-II ML), which is right for the classifier's weights but overstates
    the evidence of the reading: a reading with a new classifier has one more free quantity
    than a reading a trained classifier explains, and maximising over it hands it up to
    ``log |scales|`` nats that no lesson paid for. Under a uniform prior over the grid (log-spaced,
    so uniform in ``log s``) the reading's evidence is ``log (1/|S|) Σ_s Z_s``; the returned
    correction (``≤ 0``, ``−log |S|`` when one scale dominates, 0 when all are equal) is what
    that adds to the maximised one (MacKay 1992's Occam factor of a hyperparameter). With
    ``integrate`` False (the default, :data:`INTEGRATE_SCALE`) the correction is 0 and the fit
    is :func:`~gal_ppl.learning.laplace.fit_empirical_bayes`'s over the whole grid. ``warm``:
    :func:`~gal_ppl.learning.laplace.fit_empirical_bayes`'s, shared by the scales."""
    integrate = INTEGRATE_SCALE if integrate is None else bool(integrate)
    if not integrate:
        post, pr, _, _ = fit_empirical_bayes(x, y, prior, scales=scales, max_iter=max_iter, warm=warm)
        return post, pr, 0.0
    fits = [fit_empirical_bayes(x, y, prior, scales=(s,), max_iter=max_iter, warm=warm) for s in scales]
    evidences = torch.tensor([f[3] for f in fits], dtype=torch.float64)
    best = int(torch.argmax(evidences))
    hyper = float(torch.logsumexp(evidences, 0) - math.log(len(fits)) - evidences[best])
    return fits[best][0], fits[best][1], hyper


def conjunction_posterior(problem: Any, i: int) -> tuple[torch.Tensor | None, float] | None:
    """The exact posterior of form ``i`` alone in closed form, when it is a conjunction of
    unary attributes ``λx. c₁(x) ∧ … ∧ c_k(x)`` (else None): ``(E[w | z, G] (|O|, K) as
    float64, or None when P(G | z) = 0; log P(G | z))``. With ``p_o = Π_c σ_oc``:
    ``log P(G | z) = Σ_{o ∈ G} log p_o + Σ_{o ∉ G} log(1 − p_o)``, and ``E[w_oc]`` is 1 for
    ``o ∈ G``, ``(σ_oc − p_o) / (1 − p_o)`` for ``o ∉ G`` (``c`` in the form), ``σ_oc`` for a
    classifier not in it: the exact strategy's values to rounding. A NaN (a NaN logit) raises
    :class:`~gal_ppl.inference.NotALogProbability`, as the strategy does."""
    names = conjunctive_classifiers(problem.logical_forms[i])
    cols = list(problem.classifiers)
    if not names or len(set(names)) < len(names) or problem.target is None or any(c not in cols for c in names):
        return None   # (a repeated attribute is left to the strategy)
    ks = [cols.index(c) for c in names]
    logits = problem.logits.detach()
    target = problem.target.bool()
    with torch.no_grad():
        lg = logits[:, ks].to(torch.float64)
        log_in = torch.nn.functional.logsigmoid(lg).sum(1)
        log_out = torch.log(-torch.expm1(log_in))
        ll = check_log_likelihood(torch.where(target, log_in, log_out).sum(),
                                  f"the reading {problem.logical_forms[i]}")   # NaN: bad input, raised
        if not math.isfinite(ll):
            return None, -math.inf
        sig = torch.sigmoid(logits).to(logits.dtype)
        w = sig.clone()
        p = log_in.exp()[:, None]
        rest = ((sig[:, ks].to(torch.float64) - p) / (1 - p)).to(logits.dtype)
        w[:, ks] = torch.where(target[:, None], torch.ones_like(rest), rest)
    return w.clamp(0.0, 1.0).to(torch.float64), ll


def _log_likelihood(strategy: Any, problem: Any, exact: bool) -> float:
    """``log P(G | z, θ)`` of a one-form problem (``-inf`` when zero; NaN raises
    :class:`~gal_ppl.inference.NotALogProbability`): by the strategy's ``log_likelihood`` where
    it is the exact one (the value its posterior reports), else as its posterior's."""
    with torch.no_grad():
        if exact:
            return check_log_likelihood(strategy.log_likelihood(problem), "a reading's refit")
        post = strategy.posterior(problem)
    return float(post.log_likelihood) if post.consistent else -math.inf


def _classifiers_of(z: Any) -> list[str]:

    return sorted(classifiers_of(z))



def taught_features(model: Any, words: set[str]) -> list[int]:
    """The parser's feature indices of the taught words' lexemes and their lexeme-template items
    (:meth:`gal_ppl.ccg.parser_lexicon.ParserLexicon.lexeme_feature_indices`)."""
    return model.parser.lexeme_feature_indices(words)


def fit_parser_to_readings(model: Any, lessons: Sequence[LessonReadings], words: set[str],
                           l2: float = 1e-2, max_iter: int = 25, tol: float = 1e-8) -> float:
    """The parser's M-step for the taught words: the weights of their lexemes (and items)
    maximise ``F(θ) = Σ_l Σ_z q_l(z) log P(z | x_l; θ) − (l2/2) ‖θ_taught‖²`` (concave in θ),
    the rest of the parser held fixed, so that ``P(z | x)`` becomes the readings' posterior.

    Lessons with the same sentence share one parse (their ``q`` summed). Newton steps with
    backtracking: the gradient ``Σ Jᵀ q − l2 θ`` and the Hessian ``−Σ (Σq) Jᵀ diag(p) J − l2 I``
    (``J = ∂ log P(z | x) / ∂θ``, ``p = P(z | x)``; exact when each form has one derivation,
    the Fisher information otherwise). Written into the parser's weight tensor in place;
    returns ``F`` at the optimum."""
    idx = taught_features(model, words)
    parser = model.parser
    if not idx or not lessons:
        return 0.0
    base = parser.weights.detach().clone()
    index = torch.tensor(idx)
    groups: dict[str, tuple[Any, torch.Tensor]] = {}
    for les in lessons:
        sent = les.record.sentence
        if sent not in groups:
            groups[sent] = (les.parse, torch.zeros(len(les.forms), dtype=torch.float64))
        if [str(z) for z in groups[sent][0].logical_forms] == les.forms:
            groups[sent][1].add_(les.q)
    if not groups:
        return 0.0
    parts = list(groups.values())

    def value(sub: torch.Tensor) -> float:
        w = base.index_put((index,), sub)
        with torch.no_grad():
            return float(sum((q * p.log_probs(w).double()).sum() for p, q in parts) - 0.5 * l2 * (sub @ sub))

    sub = base[index].clone()
    f = value(sub)
    k = len(idx)
    for _ in range(max_iter):
        g = -l2 * sub.clone()
        h = -l2 * torch.eye(k, dtype=torch.float64)
        for p, q in parts:
            x = sub.clone().requires_grad_(True)
            lp = p.log_probs(base.index_put((index,), x)).double()
            jac = torch.stack([torch.autograd.grad(lp[i], x, retain_graph=True)[0] for i in range(lp.numel())])
            prob = lp.detach().exp()
            g += jac.T @ q
            h -= float(q.sum()) * (jac.T * prob) @ jac
        step = torch.linalg.solve(-h, g)
        dec = float(g @ step)
        if dec / 2 < tol:
            break
        t = 1.0
        while True:
            cand = sub + t * step
            fc = value(cand)
            if fc >= f + 0.25 * t * dec or t < 1e-6:
                break
            t *= 0.5
        sub, f = cand, fc
    with torch.no_grad():
        parser.weights.index_copy_(0, index, sub.detach().to(parser.weights.dtype))
    return f
