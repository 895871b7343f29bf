"""The size principle in feature space: a new word's extension as a tight class.

Xu & Tenenbaum (2007) get a word from a few positive examples because the hypothesis that
fits them *tightly* is likelier by the size principle. For a new classifier of the bank the
hypotheses are regions of feature space, and the tight one is a Gaussian around the word's
positives with the spread that the kinds the model already knows have among themselves
(:class:`TightClass`)::

    z = (x̃ − c) B          a summary space: a linear map of the standardised features
    Σ_w                    the known classifiers' exemplars' pooled within-class covariance
                           in z, plus ``shrink`` times its mean variance on the diagonal
    μ₊, Σ₊ = (1 + 1/n₊) Σ_w    the positives' mean (soft labels as weights) and spread
    d²(x) = (z − μ₊)ᵀ Σ₊⁻¹ (z − μ₊)

and an object is inside the new word's extension when ``d² < τ``, ``τ`` the ``quantile`` of the
known exemplars' own ``d²`` to their class means (each known kind is as tight as the new one is
taken to be). On the toys colours that region alone is too broad or too narrow in every summary
tried (docs/experiments.md), and the bank holds linear classifiers anyway. What the refit uses
(:class:`~gal_ppl.learning.fewshot.ClassifierMStep`, when a background is given by
:func:`set_background`) is :func:`anchored_mixture`: objects the model has seen, unlabelled
for the new word, in a mixture with one covariance ``Σ_w``, components at the known kinds' means,
at the word's (anchored at its positives') and free ones for kinds nobody named; each responsibility
of the word's component is an object's soft label in the refit (:func:`background_evidence`), so an
object nearer an unnamed neighbour kind than the word is a negative the lessons never showed.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import torch

from gal_ppl.errors import GalError
from gal_ppl.perception.background import backgrounds, set_background

__all__ = [
    "BACKGROUND_WEIGHT",
    "MIXTURE",
    "MeanHue",
    "MixtureOptions",
    "SummarySpace",
    "TightClass",
    "anchored_mixture",
    "background_evidence",
    "backgrounds",
    "known_claims",
    "set_background",
    "shown_kinds",
    "summary_space",
]

DT = torch.float64
#: parts of the 64 colour features (gal_ppl.perception.features.fast.color_histograms): the
#: chroma-weighted hue histogram, the hue histogram with the a*b* one, the mean and spread of
#: L*a*b*; "abhue" with the a*b* means ("abhuem"), the L*a*b* means, the chroma histogram
COLOUR_PARTS = {"hue": ((42, 54),), "abhue": ((6, 54),), "lab": ((58, 64),), "huelab": ((42, 54), (58, 64)),
                "abhuem": ((6, 54), (59, 61)), "abhuelm": ((6, 54), (58, 61)), "abhuec": ((6, 58),)}


#: the circular summaries: a linear part's columns ("circ": none), then :class:`MeanHue`'s two
CIRCULAR_PARTS = {"circ": (), "huecirc": ((42, 54),)}
#: the a*b* means' columns of the 64, and the chroma (raw, in units of 100 of a*, b*) that shrinks a grey's hue to 0
AB_MEANS, HUE_CHROMA = (59, 60), 0.05


@dataclass
class MeanHue:
    """The mean hue's direction, ``(ā, b̄) / (ρ + ρ₀)`` with ``ρ = |(ā, b̄)|`` (``ρ₀``
    ``HUE_CHROMA``: a grey object's hue is noise), from the raw a*b* means ``raw = x̃ · std +
    mean`` of standardised colour features, then ``(u − centre) / scale``: a colour word is an
    arc of hues, and two hues 25 degrees apart can share a 30-degree bin of the hue histogram."""

    mean: torch.Tensor
    std: torch.Tensor
    centre: torch.Tensor
    scale: torch.Tensor

    @staticmethod
    def direction(raw_ab: torch.Tensor) -> torch.Tensor:
        return raw_ab / (raw_ab.norm(dim=1, keepdim=True) + HUE_CHROMA)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        return (self.direction(x[:, list(AB_MEANS)] * self.std + self.mean) - self.centre) / self.scale


@dataclass
class SummarySpace:
    """``z = (x − centre) @ basis``: ``basis`` is ``(D, k)``; with ``circular``
    (:class:`MeanHue`), its two columns appended."""

    centre: torch.Tensor
    basis: torch.Tensor
    circular: MeanHue | None = None

    @property
    def dim(self) -> int:
        return self.basis.shape[1] + (0 if self.circular is None else 2)

    def __call__(self, x: Any) -> torch.Tensor:
        x = torch.as_tensor(x, dtype=DT)
        if x.ndim != 2 or x.shape[1] != self.basis.shape[0]:
            raise GalError(f"a summary space over {self.basis.shape[0]} features got shape {tuple(x.shape)}")
        z = (x - self.centre) @ self.basis
        return z if self.circular is None else torch.cat([z, self.circular(x)], 1)


def summary_space(bank: Any, channel: str, objects: Any, kind: str = "full", k: int = 8) -> SummarySpace:
    """The space a tight class lives in, for standardised features of ``channel``: ``"full"``
    (all of them), ``"pca"`` (the ``k`` leading principal components of ``objects``, standardised
    features of the model's own objects), a part of the colour features (``COLOUR_PARTS``) or
    a circular one (``CIRCULAR_PARTS``: with :class:`MeanHue`, standardised on ``objects``; an
    error on another channel's dimension)."""
    x = torch.as_tensor(objects, dtype=DT)
    d = int(bank.dims_[channel])
    if x.ndim != 2 or x.shape[1] != d:
        raise GalError(f"summary_space: objects of shape {tuple(x.shape)} for a channel of {d} features")
    if kind == "full":
        return SummarySpace(torch.zeros(d, dtype=DT), torch.eye(d, dtype=DT))
    if kind in COLOUR_PARTS:
        if d != 64:
            raise GalError(f"the {kind!r} summary needs the 64 colour features, channel {channel!r} has {d}")
        cols = [i for lo, hi in COLOUR_PARTS[kind] for i in range(lo, hi)]
        return SummarySpace(torch.zeros(d, dtype=DT), torch.eye(d, dtype=DT)[:, cols])
    if kind in CIRCULAR_PARTS:   # the mean hue's direction, standardised on ``objects``
        if d != 64 or channel not in getattr(bank, "std_", {}):
            raise GalError(f"the {kind!r} summary needs the 64 colour features and their standardisation")
        ab = list(AB_MEANS)
        std, mean = (torch.as_tensor(getattr(bank, a)[channel], dtype=DT)[ab] for a in ("std_", "mean_"))
        u = MeanHue.direction(x[:, ab] * std + mean)
        cols = [i for lo, hi in CIRCULAR_PARTS[kind] for i in range(lo, hi)]
        return SummarySpace(torch.zeros(d, dtype=DT), torch.eye(d, dtype=DT)[:, cols],
                            MeanHue(mean, std, u.mean(0), u.std(0).clamp_min(1e-6)))
    if kind == "pca":
        if not 1 <= k <= d or len(x) < 2:
            raise GalError(f"pca summary: k = {k} components of {d} features from {len(x)} objects")
        c = x.mean(0)
        _, _, vt = torch.linalg.svd(x - c, full_matrices=False)
        return SummarySpace(c, vt[:k].T.contiguous())
    raise GalError(f"unknown summary space {kind!r} (full, pca, {', '.join([*COLOUR_PARTS, *CIRCULAR_PARTS])})")


def _pooled(blocks: Sequence[torch.Tensor], shrink: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The blocks centred on their own means, and their pooled covariance plus ``shrink`` times
    its mean variance on the diagonal."""
    centred = torch.cat([b - b.mean(0) for b in blocks])
    cov = centred.T @ centred / len(centred)
    ridge = float(shrink) * float(torch.diagonal(cov).mean().clamp_min(1e-12))
    return centred, 0.5 * (cov + cov.T) + ridge * torch.eye(cov.shape[0], dtype=DT)


@dataclass
class TightClass:
    """The new word's Gaussian (module docstring) in ``space``: ``mean`` μ₊, ``precision``
    Σ₊⁻¹, ``threshold`` τ."""

    space: SummarySpace
    mean: torch.Tensor
    precision: torch.Tensor
    threshold: float

    @classmethod
    def fit(cls, space: SummarySpace, x: Any, y: Any, classes: Sequence[torch.Tensor], shrink: float = 0.1,
            quantile: float = 0.99) -> TightClass:
        """From standardised features ``x`` with soft labels ``y`` (the positives) and the
        known classifiers' standardised exemplars ``classes`` (one block each; those with at
        least two objects give the within-class spread)."""
        z = space(x)
        y = torch.as_tensor(y, dtype=DT).reshape(-1)
        if len(y) != len(z):
            raise GalError(f"TightClass.fit: {len(y)} labels for {len(z)} objects")
        n_pos = float(y.sum())
        if n_pos <= 0:
            raise GalError("TightClass.fit needs at least one positive")
        if not 0 < quantile <= 1 or shrink < 0:
            raise GalError(f"TightClass.fit: quantile in (0, 1] and shrink >= 0, got {quantile!r}, {shrink!r}")
        blocks = [space(b) for b in classes if len(b) >= 2]
        if not blocks:
            raise GalError("TightClass.fit needs a known class with two exemplars (the within-class spread)")
        centred, cov = _pooled(blocks, shrink)
        prec = torch.cholesky_inverse(torch.linalg.cholesky(cov))
        d2_known = (centred @ prec * centred).sum(1)
        tau = float(torch.quantile(d2_known, float(quantile)))
        mean = (y[:, None] * z).sum(0) / n_pos
        return cls(space, mean, prec / (1.0 + 1.0 / max(1.0, n_pos)), tau)

    def distance2(self, x: Any) -> torch.Tensor:
        """``d²`` of each object (standardised features) to the word's mean."""
        r = self.space(x) - self.mean
        return (r @ self.precision * r).sum(1)

    def inside(self, x: Any) -> torch.Tensor:
        """Whether each object lies in the tight extension (``d² < τ``)."""
        return self.distance2(x) < self.threshold

    def negative_weights(self, x: Any, soft: bool = False) -> torch.Tensor:
        """Each object's weight as a negative of the word: 1 outside the extension, 0 inside;
        ``soft``: ``σ((d² − τ) / 2)``, the outside's log-odds at a Gaussian's half-``d²`` scale."""
        d2 = self.distance2(x)
        if soft:
            return torch.sigmoid(0.5 * (d2 - self.threshold))
        return (d2 >= self.threshold).to(DT)


#: EM steps each start of :func:`anchored_mixture` gets before the likeliest goes on
SCREEN = 8


def anchored_mixture(space: SummarySpace, x: Any, y: Any, classes: Sequence[torch.Tensor], background: Any,
                     free: int | Sequence[int] = 3, **options: Any) -> torch.Tensor:
    """:func:`mixture_fit`'s responsibilities of the word; with ``free`` a sequence of counts,
    those of the count of largest BIC, ``log L − ½ p log N`` with ``p = free (k + 1)`` free
    parameters (the free components' means and mixing weights), a Dirichlet-process-like
    choice of how many kinds nobody named the background holds (the first of ties)."""
    if isinstance(free, int):
        return mixture_fit(space, x, y, classes, background, free=free, **options)[0]
    fits = []
    for f in free:
        r, ll, n = mixture_fit(space, x, y, classes, background, free=int(f), **options)
        k = space.dim
        fits.append((ll - 0.5 * int(f) * (k + 1) * math.log(n), r))
    if not fits:
        raise GalError("anchored_mixture: free should be a count or a non-empty sequence of counts")
    return max(fits, key=lambda t: t[0])[1]


def mixture_fit(space: SummarySpace, x: Any, y: Any, classes: Sequence[torch.Tensor], background: Any,
                free: int = 3, shrink: float = 0.1, iters: int = 30, fix_new: bool = False,
                restarts: int = 1, seed: int = 0, tol: float = 1e-7,
                cov_prior: float | None = None, new_prior: float = 0.0, merge: float = 0.0,
                claims: Any = None, seed_negatives: bool = False, new_scale: float = 1.0,
                full: bool = False) -> tuple[torch.Tensor, float, int]:
    """``P(new word | object)`` for each ``background`` object under a Gaussian mixture with
    one shared covariance (the known kinds' within-class ``Σ_w``, fixed): one component per known
    classifier (its exemplars' mean, fixed), one for the new word (started at the lessons'
    positives, which stay in it) and ``free`` components for kinds the model has no word for
    (started at the background objects farthest from every other component, then fitted by EM
    with the mixing weights, ``iters`` EM steps at most, until no mixing weight moves by ``tol``;
    of ``restarts`` starts, k-means++ ones after the first, seeded by ``seed``, the likeliest
    after ``SCREEN`` steps goes on). The lessons' negatives (``y`` near 0) are in the data too, with no
    share of the new word's component. ``cov_prior`` (a number of objects ``ν₀``): the shared
    covariance is fitted too, its MAP ``(ν₀ Σ_w + Σ_n Σ_k r_nk (z_n − μ_k)(z_n − μ_k)ᵀ) / (ν₀ + N)``
    at each M-step (``None``: fixed at ``Σ_w``); ``new_prior`` (without ``fix_new``): the word's
    mean is the MAP ``(n₀ μ₊ + Σ_n r_n0 z_n) / (n₀ + Σ_n r_n0)``, anchored at the positives'
    mean ``μ₊`` by ``n₀`` pseudo-objects (0: the plain EM mean); ``merge`` > 0: a free component
    whose mean's ``d²`` to the word's is under ``merge`` times the smallest ``d²`` between two
    known kinds' means is taken for part of the word (its responsibility added to the word's).
    ``claims`` (``(n_background + n_lessons, n_known)`` booleans, the rows in that order and the
    columns those of ``classes`` with two exemplars: whether each known classifier fires on the
    object): an object some known classifier claims belongs to the claiming known components
    only, one none claims to the word's and the free components only (a lesson positive stays
    the word's): the trained classifiers decide the known kinds, the mixture only what they
    leave unexplained.
    ``seed_negatives``: every start puts its free components first at the lessons' negatives
    (those no known classifier claims, with ``claims``), farthest first, while one lies more
    than ``2k`` (``k`` the summary's dimension: twice a kind's mean squared spread) from every
    component so far: kinds the lessons showed not to be the word.
    ``new_scale`` (> 0; with a fixed covariance only): the word's component has covariance
    ``new_scale · Σ_w`` (below 1: the size principle inside the mixture, the word's extent
    tighter than a known kind's).
    Returns the new component's responsibilities, the fit's log-likelihood and its number of
    objects; with ``full``, instead of the first, every component's responsibilities of every
    object, ``(n_background + n_lessons, 1 + free + n_known)`` (the word's column first, then the
    free components', then the known kinds'; ``merge`` not applied)."""
    z_bg = space(background)
    z = space(x)
    y = torch.as_tensor(y, dtype=DT).reshape(-1)
    blocks = [space(b) for b in classes if len(b) >= 2]
    if not new_scale > 0 or (new_scale != 1.0 and cov_prior is not None):
        raise GalError(f"anchored_mixture: new_scale > 0, and only with a fixed covariance, got {new_scale!r}")
    if not blocks or float(y.sum()) <= 0 or free < 0:
        raise GalError("anchored_mixture needs known classes with two exemplars, a positive and free >= 0")
    _, cov = _pooled(blocks, shrink)
    chol = torch.linalg.cholesky(cov)

    def white(a):   # coordinates in which Σ_w is the identity: d² is a squared distance
        return torch.linalg.solve_triangular(chol, a.T, upper=False).T

    z_bg, z = white(z_bg), white(z)
    fixed = white(torch.stack([b.mean(0) for b in blocks]))
    new_mean = (y[:, None] * z).sum(0) / float(y.sum())

    def d2(pts, means):
        return ((pts * pts).sum(1, keepdim=True) - 2 * pts @ means.T + (means * means).sum(1)).clamp_min(0)

    pts = torch.cat([z_bg, z])
    n_bg = len(z_bg)
    mask = torch.ones(len(pts), 1 + free + len(fixed), dtype=DT)
    mask[n_bg:, 0] = y           # a lesson positive is the word's; a negative is not
    mask[n_bg:, 1:] = (1 - y)[:, None]
    if claims is not None:
        cl = torch.as_tensor(claims).to(torch.bool).clone()
        if tuple(cl.shape) != (len(pts), len(fixed)):
            raise GalError(f"mixture claims: shape {tuple(cl.shape)} for {len(pts)} objects and "
                           f"{len(fixed)} known kinds")
        cl[n_bg:] &= (y <= 0.5)[:, None]          # a lesson positive is the word's whatever a known one says
        claimed = cl.any(1)
        mask[:, 1 + free:] = torch.where(claimed[:, None], cl.to(DT), torch.zeros_like(mask[:, 1 + free:]))
        mask[:, :1 + free] *= (~claimed).to(DT)[:, None]
    log_mask = mask.clamp_min(1e-300).log()
    pp = (pts * pts).sum(1)[None, :, None]
    # the fixed components' part of d², the same in every step and start
    d2_fixed = d2(pts, fixed)[None]

    def em(means, pi, steps, chol=None):
        """``steps`` EM steps of every start at once (``means`` ``(R, 1 + free, k)``, ``pi``
        ``(R, K)``, ``chol`` the covariances' Cholesky factors ``(R, k, k)`` or ``None``; a start
        stops once none of its mixing weights moves by ``tol``): the means, the mixing weights,
        the responsibilities, the log-likelihoods ``(R,)`` and the factors."""

        def logits(means, pi, chol):
            if chol is None:
                moving = (pp - 2 * pts @ means.transpose(1, 2) + (means * means).sum(2)[:, None, :]).clamp_min(0)
                if new_scale != 1.0:   # the word's covariance new_scale · Σ_w: d² / s + k log s
                    moving = torch.cat([moving[:, :, :1] / new_scale + pts.shape[1] * math.log(new_scale),
                                        moving[:, :, 1:]], 2)
                return -0.5 * torch.cat([moving, d2_fixed.expand(len(means), -1, -1)], 2) + pi.log()[:, None, :]
            allm = torch.cat([means, fixed.expand(len(means), -1, -1)], 1)            # (R, K, k)
            res = pts[None, :, None, :] - allm[:, None, :, :]                          # (R, N, K, k)
            sol = torch.linalg.solve_triangular(chol[:, None], res.transpose(2, 3), upper=False)
            logdet = torch.log(torch.diagonal(chol, dim1=1, dim2=2)).sum(1)          # ½ log|Σ|
            return -0.5 * (sol * sol).sum(2) - logdet[:, None, None] + pi.log()[:, None, :]

        def cov_step(r, means):
            allm = torch.cat([means, fixed.expand(len(means), -1, -1)], 1)
            res = pts[None, :, None, :] - allm[:, None, :, :]
            scatter = torch.einsum("rnk,rnki,rnkj->rij", r, res, res)
            cov = (cov_prior * torch.eye(pts.shape[1], dtype=DT) + scatter) / (cov_prior + len(pts))
            return torch.linalg.cholesky(0.5 * (cov + cov.transpose(1, 2)))

        if chol is None and cov_prior is not None:
            chol = torch.eye(pts.shape[1], dtype=DT).expand(len(means), -1, -1)
        active = torch.ones(len(means), dtype=torch.bool)
        for _ in range(steps):
            r = torch.softmax(logits(means, pi, chol), 2) * mask
            r = r / r.sum(2, keepdim=True).clamp_min(1e-300)
            nk = r.sum(1)
            new_pi = (nk / nk.sum(1, keepdim=True)).clamp_min(1e-6)
            upd = (r[:, :, :1 + free].transpose(1, 2) @ pts) / nk[:, :1 + free, None].clamp_min(1e-12)
            upd = torch.where(nk[:, :1 + free, None] > 1e-9, upd, means)   # an emptied component stays put
            if fix_new:
                upd[:, 0] = new_mean
            elif new_prior:   # the word's mean a MAP, its prior the positives' mean worth ``new_prior`` objects
                upd[:, 0] = (new_prior * new_mean + (r[:, :, 0].unsqueeze(1) @ pts)[:, 0]) / (new_prior + nk[:, :1])
            moved = (new_pi - pi).abs().amax(1)
            means = torch.where(active[:, None, None], upd, means)
            pi = torch.where(active[:, None], new_pi, pi)
            if chol is not None:   # the shared covariance's MAP, Σ_w (the identity here) its prior mean
                chol = torch.where(active[:, None, None], cov_step(r, means), chol)
            active = active & (moved >= tol)
            if not bool(active.any()):
                break
        logit = logits(means, pi, chol)
        r = torch.softmax(logit, 2) * mask
        ll = torch.logsumexp(logit + log_mask, 2).sum(1)
        return means, pi, r / r.sum(2, keepdim=True).clamp_min(1e-300), ll, chol

    screen = iters if restarts <= 1 else min(iters, SCREEN)
    unexplained = z[:0]
    if seed_negatives:   # the lessons' negatives (no known classifier's, with claims): kinds that are not the word
        keep = y <= 0.5
        if claims is not None:
            keep = keep & ~claimed[n_bg:]
        unexplained = z[keep]
    starts = []
    for restart in range(max(1, restarts)):
        g = torch.Generator().manual_seed(seed + restart)
        start = [new_mean]
        for _ in range(free):   # k-means++ starts (farthest-point for restart 0) for the kinds nobody named
            if len(unexplained):   # first the lessons' negatives no known kind explains, a kind apart
                far_n = d2(unexplained, torch.cat([torch.stack(start), fixed])).min(1).values
                if float(far_n.max()) > 2 * pts.shape[1]:
                    start.append(unexplained[int(far_n.argmax())])
                    continue
            far = d2(z_bg, torch.cat([torch.stack(start), fixed])).min(1).values
            j = int(far.argmax()) if restart == 0 else int(torch.multinomial(far / far.sum(), 1, generator=g))
            start.append(z_bg[j])
        starts.append(torch.stack(start))
    k_all = mask.shape[1]
    means, pi, r, ll, chol = em(torch.stack(starts), torch.full((len(starts), k_all), 1.0 / k_all, dtype=DT),
                                screen)
    i = int(torch.argmax(ll))   # the first of the likeliest, as a strict ">" over the starts in order
    best = means[i:i + 1], pi[i:i + 1], r[i:i + 1], ll[i:i + 1], None if chol is None else chol[i:i + 1]
    if screen < iters:        # the likeliest start after the screening steps goes on to ``iters``
        best = em(best[0], best[1], iters - screen, best[4])
    if full:
        return best[2][0], float(best[3][0]), len(pts)
    r = best[2][0, :n_bg]
    if merge and free:
        # a free component nearer the word than ``merge`` times the closest two known kinds are
        # to each other is the word's own (a kind split in two), not a kind nobody named
        # (with one known kind there is no such scale, and nothing merges)
        gap = float(d2(fixed, fixed).fill_diagonal_(float("inf")).min()) if len(fixed) > 1 else 0.0
        near = d2(best[0][0, 1:], best[0][0, :1])[:, 0] < merge * gap
        return r[:, 0] + (r[:, 1:1 + free] * near.to(DT)).sum(1), float(best[3][0]), len(pts)
    return r[:, 0], float(best[3][0]), len(pts)


def shown_kinds(resp: torch.Tensor, n_background: int, y: Any, free: int) -> torch.Tensor:
    """How surely each background object is of a kind the lessons showed not to be the word:
    ``c_i = Σ_k s_k r_ik`` over the free components ``k`` of :func:`mixture_fit`'s full
    responsibilities ``resp`` (background rows first, then the lessons' objects with labels
    ``y``), ``s_k = 1 − Π_n (1 − r_nk)`` over the lessons' negatives ``n`` (``y ≤ 0.5``): the
    chance that at least one object the lessons left unpointed is of kind ``k``. A kind nobody
    named that a lesson showed as a negative is evidence against the word; one the lessons never
    showed (possibly the word's own kind split off) is not."""
    resp = torch.as_tensor(resp, dtype=DT)
    y = torch.as_tensor(y, dtype=DT).reshape(-1)
    if resp.ndim != 2 or resp.shape[0] != n_background + len(y) or not 0 <= free < resp.shape[1]:
        raise GalError(f"shown_kinds: responsibilities {tuple(resp.shape)} for {n_background} background "
                       f"objects, {len(y)} lesson objects and {free} free components")
    neg = resp[n_background:][y <= 0.5, 1:1 + free]
    s = 1.0 - torch.prod(1.0 - neg.clamp(0, 1), 0) if len(neg) else torch.zeros(free, dtype=DT)
    return resp[:n_background, 1:1 + free] @ s


#: the page's refit's defaults with a background (chosen on the validation split of
#: ``benchmarks/fewshot_generative.py`` and ``fewshot_diagnose.py``; docs/experiments.md, "(14),
#: colour": 4 free components, 87.6% against 86.2% with 3 on validation)
@dataclass(frozen=True)
class MixtureOptions:
    """How :func:`background_evidence` labels a background: :func:`summary_space`'s ``space``
    and :func:`anchored_mixture`'s other arguments."""

    #: "circ", the mean hue's direction (:class:`MeanHue`; docs/experiments.md, "(52), colour6":
    #: 91.1% against the hue histogram's 90.1% on validation)
    space: str = "circ"
    free: int = 4
    shrink: float = 0.1
    restarts: int = 6
    #: the word's mean fitted, a MAP anchored at the positives' by ``new_prior`` pseudo-objects
    #: (about a kind's count in a background; "(52), colour6": 91.6% against 91.1% fixed)
    fix_new: bool = False
    new_prior: float = 100.0
    #: whether the known classifiers' own verdicts fix which objects are known kinds
    #: (:func:`mixture_fit`'s ``claims``; on since the new colour's refit weighs the a*b* and hue
    #: features alone, ``fewshot.REFIT_COLUMNS``: 89.6% against 88.8% without on validation)
    claims: bool = True
    #: the weight a background object of a kind the lessons showed as a negative adds, times
    #: how surely it is of such a kind (:func:`shown_kinds`), over the background's size (0: none;
    #: 30, chosen again for the "circ" mixture, "(58), colour7": 91.8% against 10's 91.6%)
    shown_weight: float = 30.0


MIXTURE = MixtureOptions()
#: the background objects' total weight in a new classifier's refit
BACKGROUND_WEIGHT = 3.0


def known_claims(bank: Any, names: Sequence[str], rows: torch.Tensor) -> torch.Tensor:
    """``(n, len(names))`` booleans: whether each classifier of ``names`` fires (``P > 0.5``) on
    each of the standardised ``rows``."""
    w = torch.stack([bank.weight[c].detach().to(DT).reshape(-1) for c in names], 1)
    b = torch.stack([bank.bias[c].detach().to(DT).reshape(()) for c in names])
    return rows.to(DT) @ w + b > 0


def background_evidence(model: Any, channel: str, x: torch.Tensor, y: torch.Tensor,
                        classes: Sequence[torch.Tensor], weight: float | None = None,
                        names: Sequence[str] | None = None
                        ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
    """The background of ``channel`` (:func:`set_background`) as soft-labelled data for a new
    classifier whose lessons are ``x`` (standardised) with soft labels ``y``: each object's
    label its :func:`anchored_mixture` responsibility of the new word given the lessons' hard
    labels (``y > 0.5``; the last few fits are kept), its weight ``(weight + S c_i) / n``
    (``weight`` default ``BACKGROUND_WEIGHT``, ``S`` ``MIXTURE.shown_weight``, ``c_i``
    :func:`shown_kinds`: kinds nobody named that a lesson left unpointed weigh more).
    ``names``: the known classifiers of ``classes`` (one each), whose verdicts are the
    mixture's ``claims`` when ``MIXTURE.claims`` is set. ``None`` without a background,
    positives or known classes."""
    from gal_ppl.learning.lesson_state import standardised_features  # noqa: PLC0415  a sibling, kept off import

    raw = backgrounds(model).get(channel)
    hard = (torch.as_tensor(y, dtype=DT).reshape(-1) > 0.5).to(DT)
    if raw is None or float(hard.sum()) <= 0 or not [b for b in classes if len(b) >= 2]:
        return None
    bg = standardised_features(model.bank, channel, raw)
    # the mixture sees the lessons' hard labels, so it is a function of the kept lessons alone:
    # a lesson's refit rounds (and its looks) share one fit
    o = MIXTURE
    claims = None
    if o.claims and names is not None:
        if len(names) != len(classes) or any(len(b) < 2 for b in classes):
            raise GalError("background_evidence: one known classifier name per class of two or more exemplars")
        claims = known_claims(model.bank, names, torch.cat([bg, x.detach().to(DT)]))
    key = (channel, len(bg), x.detach().to(DT).numpy().tobytes(), hard.numpy().tobytes(),
           tuple(float(b.sum()) for b in classes), o, None if claims is None else claims.numpy().tobytes())
    cache = model.__dict__.setdefault("_fewshot_background_fits", {})
    if key not in cache:
        space = summary_space(model.bank, channel, bg, o.space)
        resp = mixture_fit(space, x, hard, classes, bg, free=o.free, shrink=o.shrink, restarts=o.restarts,
                           fix_new=o.fix_new, new_prior=o.new_prior, claims=claims, full=True)[0]
        cache[key] = (resp[:len(bg), 0], shown_kinds(resp, len(bg), hard, o.free))
        while len(cache) > 8:
            cache.pop(next(iter(cache)))
    w = BACKGROUND_WEIGHT if weight is None else float(weight)
    r, shown = cache[key]
    return bg, r.clamp(0, 1), (w + o.shown_weight * shown) / len(bg)
