"""Convergence diagnostics for several MCMC chains: split-R-hat and multi-chain ESS.

``samples`` are (chains, n, V) arrays (bool or float), one column per scalar quantity (here
the indicator of a boolean variable, so its mean is a marginal probability).

- :func:`split_rhat_ess` follows Vehtari, Gelman, Simpson, Carpenter & Bürkner, "Rank-
  normalization, folding, and localization: an improved R-hat for assessing convergence of
  MCMC", Bayesian Analysis 16(2), 2021 (and Stan's ``ess_bulk`` code), without the rank
  normalisation (which does nothing useful for 0/1 indicators): each chain is split in two
  halves; with ``M`` half-chains of length ``N``, ``W`` the mean within-chain variance and
  ``B/N`` the variance of the chain means,

      var⁺ = (N-1)/N · W + B/N,       R̂ = sqrt(var⁺ / W),
      ρ_t  = 1 − (W − mean_m acov_m(t)) / var⁺,
      τ    = −1 + 2 Σ_k P_k,  P_k = ρ_{2k} + ρ_{2k+1}  (Geyer's initial positive, monotone sequence),
      ESS  = M N / τ   (capped at M N).

  Because ``var⁺`` contains the *between*-chain variance, chains stuck in different modes get
  ``ρ_t ≈ 1`` at every lag, hence ``ESS ≈ M/2`` (about one draw per chain) and ``R̂ ≫ 1``;
  batch means inside one long chain cannot see that.
- :func:`batch_means_ess` (Flegal & Jones 2010) is the older per-run estimate, kept for
  comparison: it only sees disagreement at the scale of a batch.

Constant quantities (the same value in every sample) get ``nan`` for both ESS and R̂.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["batch_means_ess", "split_rhat_ess"]


def _autocov(x: np.ndarray) -> np.ndarray:
    """Biased autocovariance per chain and lag: (M, N, V) -> (M, N, V), via FFT."""
    m, n, v = x.shape
    xc = x - x.mean(axis=1, keepdims=True)
    size = 1 << (2 * n - 1).bit_length()
    f = np.fft.rfft(xc, n=size, axis=1)
    acov = np.fft.irfft(f * np.conj(f), n=size, axis=1)[:, :n]
    return acov / n


def split_rhat_ess(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(ess, rhat)`` per quantity (V,) of ``samples`` (chains, n, V); see the module docstring.

    Needs ``n >= 4`` (two halves of at least two draws); otherwise both are ``nan``. A quantity
    constant inside every half-chain but not across them gets ``R̂ = inf``."""
    x = np.asarray(samples, dtype=np.float64)
    c, n, v = x.shape
    half = n // 2
    if half < 2:
        return np.full(v, np.nan), np.full(v, np.nan)
    x = np.concatenate([x[:, :half], x[:, n - half:]], axis=0)      # (2C, half, V)
    m, n = x.shape[0], half
    acov = _autocov(x)                                              # (M, N, V)
    chain_var = acov[:, 0] * n / (n - 1)
    w = chain_var.mean(axis=0)
    b_over_n = x.mean(axis=1).var(axis=0, ddof=1)
    var_plus = (n - 1) / n * w + b_over_n
    with np.errstate(divide="ignore", invalid="ignore"):
        rhat = np.where(w > 0, np.sqrt(var_plus / w), np.inf)
        rho = 1.0 - (w[None] - acov.mean(axis=0)) / var_plus[None]   # (N, V)
    rho[0] = 1.0
    pairs = n // 2
    p = rho[: 2 * pairs].reshape(pairs, 2, v).sum(axis=1)            # (pairs, V)
    keep = np.cumprod(p > 0, axis=0).astype(bool)                    # initial positive sequence
    p = np.minimum.accumulate(np.where(keep, p, 0.0), axis=0)        # ... made monotone
    tau = -1.0 + 2.0 * p.sum(axis=0)
    tau = np.maximum(tau, 1.0 / math.log10(max(m * n, 10)))          # Stan's guard
    ess = np.minimum(m * n / tau, float(m * n))
    const = ~(var_plus > 0)
    return np.where(const, np.nan, ess), np.where(const, np.nan, rhat)


def batch_means_ess(samples: np.ndarray) -> np.ndarray:
    """Effective sample size per variable by batch means (Flegal & Jones 2010).

    ``samples`` (chains, n, V). Each chain is cut into ``floor(sqrt(n))`` batches; with ``L``
    the batch length, ``ESS = n_total · var(x) / (L · var(batch means))``, capped at
    ``n_total``. It overstates the ESS of chains stuck in different modes when each chain's
    batches agree with each other less than the chains disagree (see
    :func:`split_rhat_ess`). Constant variables get ``nan``.
    """
    x = np.asarray(samples, dtype=np.float64)
    c, n, v = x.shape
    nb = max(math.isqrt(n), 1)
    length = n // nb
    if length < 1 or c * nb < 2:
        return np.full(v, np.nan)
    bm = x[:, : nb * length].reshape(c, nb, length, v).mean(axis=2).reshape(c * nb, v)
    var_x = x.reshape(c * n, v).var(axis=0, ddof=1)
    var_bm = bm.var(axis=0, ddof=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        ess = np.where(var_bm > 0, c * n * var_x / (length * var_bm), float(c * n))
    ess = np.minimum(ess, c * n)
    return np.where(var_x > 0, ess, np.nan)
