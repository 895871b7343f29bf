"""The classifier bank: one logistic-regression attribute classifier per logical constant.

The paper's perception model (Matuszek et al. 2012, section 4.2): every classifier ``c`` is
bound to one feature channel (colour or shape) and gives
``P(w[o, c] = 1 | o) = sigmoid(theta_c . phi_channel(o))``, independently across objects and
classifiers. Relation classifiers (``left_of``, ``near``, ...) live on the pair channel
``relation`` and read the features of an ordered pair of objects instead,
``P(r(o1, o2) = 1 | O) = sigmoid(theta_r . psi(o1, o2))`` (:meth:`relation_logits`).
:meth:`ClassifierBank.logits` returns ``theta_c . phi(o)`` for all objects and the requested
classifiers in one batched call (one matrix product per channel), and is
differentiable with respect to the leaf tensors of :meth:`ClassifierBank.parameters`, which the
online learner steps along the expected gradient (eq. 9).

Features are standardised per channel, ``(x - mean) / std``, with statistics fitted at
supervised training (:meth:`fit`) and shared by every classifier of that channel, including
those added later (``NEW0, NEW1, ...``). A feature with (almost) no spread in the training data
(a colour-histogram bin no training object fills) gets the floor ``STD_FLOOR`` times the
channel's median spread instead of its own (:func:`floored_std`): dividing by a spread of
1e-6 would turn a new object's small value there into a ~1e5 standardised feature, on which
a classifier fitted later (a new word's) could rest its whole decision. :meth:`fit` also keeps
up to ``EXEMPLARS`` positive objects' raw features per classifier (``exemplars_``), evenly
spread over the positives: what a new word's prior needs to know of the known attributes'
extensions (:func:`gal_ppl.learning.laplace.exclusive_prior`). Saving and loading are
:mod:`gal_ppl.perception.bank_io`'s (JSON plus tensors; nothing is ever unpickled).

Example::

    bank = ClassifierBank(l2=1e-2)
    bank.add("red", "color"); bank.add("cube", "shape")
    bank.fit({"red": (X_color, y_red), "cube": (X_shape, y_cube)})
    bank.logits({"color": Xc, "shape": Xs}, ["red", "cube"])    # (|O|, 2)
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.autograd.function import once_differentiable

from gal_ppl.eager_optim import LBFGS
from gal_ppl.errors import GalError
from gal_ppl.estimator import Estimator, learned_alias
from gal_ppl.perception.bank_io import load_bank, save_bank
from gal_ppl.perception.relations import ANTISYMMETRIC_PAIR_CHANNELS

#: a feature's standard deviation is at least this times its channel's median (:func:`floored_std`);
#: 1e-3 cost gal demo 0.02 of Joint F1 (docs/model.md), 1e-4 gives the same as no floor there
STD_FLOOR = 1e-4
#: positive objects kept per classifier by :meth:`ClassifierBank.fit` (``exemplars_``)
EXEMPLARS = 64

__all__ = ["EXEMPLARS", "STD_FLOOR", "ClassifierBank", "floored_std"]


def floored_std(std: np.ndarray, floor: float = STD_FLOOR) -> np.ndarray:
    """``max(std_d, floor · median_d' std_d')`` per feature ``d``, the median over the features
    with any spread (1.0 when none has any). A feature constant in the training data carries
    no information about the classifiers fitted there; with this floor a new object's value on
    it is standardised on the scale of the channel's typical feature instead of blowing up."""
    std = np.asarray(std, dtype=np.float64)
    spread = std[std > 1e-12]
    typical = float(np.median(spread)) if spread.size else 1.0
    return np.maximum(std, max(floor * typical, 1e-12))


def _exemplars(x: np.ndarray, y: np.ndarray, cap: int = EXEMPLARS) -> torch.Tensor | None:
    """Up to ``cap`` distinct rows of ``x`` with ``y > 0.5``, evenly spaced in sorted order
    (deterministic); None when there are none."""
    pos = np.unique(np.asarray(x, dtype=np.float64)[np.asarray(y) > 0.5], axis=0)
    if len(pos) == 0:
        return None
    idx = np.unique(np.linspace(0, len(pos) - 1, min(cap, len(pos))).round().astype(int))
    return torch.tensor(pos[idx], dtype=torch.float64)


class _Layout:
    """How :meth:`ClassifierBank.logits` lays out a tuple of classifier names: the names grouped
    by channel (in order of first appearance), each group's output columns, and the
    permutation from the groups' concatenation to ``names`` order (None when it is the
    identity)."""

    __slots__ = ("groups", "inverse")

    def __init__(self, names: tuple[str, ...], channel_of: Mapping[str, str]):
        by_channel: dict[str, list[int]] = {}
        for k, n in enumerate(names):
            by_channel.setdefault(channel_of[n], []).append(k)
        order = [k for cols in by_channel.values() for k in cols]
        identity = order == list(range(len(names)))
        self.groups = tuple((ch, tuple(names[k] for k in cols), tuple(cols),
                             None if len(by_channel) == 1 else torch.tensor(cols))
                            for ch, cols in by_channel.items())
        self.inverse = None
        if not identity:
            inverse = [0] * len(order)
            for p, k in enumerate(order):
                inverse[k] = p
            self.inverse = torch.tensor(inverse)


def _bank_forward(layout: _Layout, xs: list[torch.Tensor], params) -> torch.Tensor:
    """The values of :class:`_BankLogits` (its forward; without a graph under ``no_grad``)."""
    blocks, i = [], 0
    for (_, group, _, _), x in zip(layout.groups, xs):
        k = 2 * len(group)
        w = torch.cat(params[i:i + k:2]).view(len(group), -1)   # (K_ch, D): torch.stack's values, fewer ops
        b = torch.stack(params[i + 1:i + k:2])                   # (K_ch,)
        blocks.append(x @ w.T + b)
        i += k
    out = blocks[0] if len(blocks) == 1 else torch.cat(blocks, dim=1)
    if layout.inverse is not None:
        out = out[:, layout.inverse]
    return out


class _BankLogits(torch.autograd.Function):
    """``x_ch @ W_ch.T + b_ch`` per channel group of a :class:`_Layout`, columns in names order,
    as one autograd node over the classifiers' own (weight, bias) leaves."""

    @staticmethod
    def forward(ctx, layout: _Layout, xs: list[torch.Tensor], *params: torch.Tensor) -> torch.Tensor:
        out = _bank_forward(layout, xs, params)
        ctx.layout, ctx.xs = layout, xs
        return out

    @staticmethod
    @once_differentiable
    def backward(ctx, grad: torch.Tensor):
        out: list[torch.Tensor | None] = [None, None]
        for (_, _, _, cols), x in zip(ctx.layout.groups, ctx.xs):
            g = grad if cols is None else grad[:, cols]
            gw = g.t().mm(x)          # what autograd gives W of x @ W.T (mm's column-major case)
            gb = g.sum(0)
            for w_row, b_row in zip(gw.unbind(0), gb.unbind(0)):
                out += (w_row, b_row)
        return tuple(out)


class ClassifierBank(Estimator):
    """K logistic-regression classifiers, each bound to a channel; see the module docstring.

    An estimator of scikit-learn's contract (:mod:`gal_ppl.estimator`): ``dims`` (channel
    dimensions known in advance), ``dtype``, ``l2`` and ``max_iter`` are stored as given
    (:meth:`get_params`); the learned state ends in ``_``: ``names_``, ``channel_of_``,
    ``dims_`` (the dimensions known now), ``weight_``, ``bias_``, ``mean_``, ``std_``. The
    older names without ``_`` (``bank.weight``, ``bank.channel_of``, ...) are aliases of the
    same objects; ``bank.dims`` is the hyperparameter. ``exemplars_``: up to ``EXEMPLARS``
    positive objects' raw features per classifier trained by :meth:`fit` (module docstring).
    """

    names = learned_alias("names_")
    channel_of = learned_alias("channel_of_")
    weight = learned_alias("weight_")
    bias = learned_alias("bias_")
    mean = learned_alias("mean_")
    std = learned_alias("std_")

    def __init__(self, dims: Mapping[str, int] | None = None, dtype: torch.dtype = torch.float64,
                 l2: float = 1e-2, max_iter: int = 200):
        self.dims = dims
        self.dtype = dtype
        self.l2 = l2
        self.max_iter = max_iter
        self.dims_: dict[str, int] = dict(dims or {})
        self.names_: list[str] = []
        self.channel_of_: dict[str, str] = {}
        self.weight_: dict[str, torch.Tensor] = {}
        self.bias_: dict[str, torch.Tensor] = {}
        self.mean_: dict[str, torch.Tensor] = {}   # per-channel standardisation
        self.std_: dict[str, torch.Tensor] = {}
        self.exemplars_: dict[str, torch.Tensor] = {}   # classifier -> (k, D) raw positive features
        self._pending: dict[str, tuple[float, torch.Generator | None]] = {}
        self._standardised: dict[tuple[str, int], tuple] = {}   # see _standardise
        self._layouts: dict[tuple[str, ...], _Layout] = {}       # see _logits

    # ------------------------------------------------------------------ structure
    @property
    def channels(self) -> list[str]:
        """The channel of each classifier, in ``names`` order."""
        return [self.channel_of_[n] for n in self.names_]

    def __len__(self) -> int:
        return len(self.names_)

    def __contains__(self, name: str) -> bool:
        return name in self.channel_of_

    def add(self, name: str, channel: str, init_scale: float = 0.0,
            generator: torch.Generator | None = None) -> None:
        """Add classifier ``name`` on ``channel``, weights zero or ``N(0, init_scale^2)`` noise
        from ``generator`` (created when the channel's dimension is known)."""
        if name in self.channel_of_:
            raise GalError(f"classifier {name!r} is already in the bank")
        self.names_.append(name)
        self.channel_of_[name] = channel
        self._pending[name] = (float(init_scale), generator)
        if channel in self.dims_:
            self._materialise(name)

    def _materialise(self, name: str) -> None:
        scale, gen = self._pending.pop(name)
        d = self.dims_[self.channel_of_[name]]
        w = torch.zeros(d, dtype=self.dtype)
        if scale > 0:
            w = torch.randn(d, generator=gen, dtype=self.dtype) * scale
        self.weight_[name] = w.requires_grad_(True)
        self.bias_[name] = torch.zeros((), dtype=self.dtype).requires_grad_(True)

    def _set_dim(self, channel: str, d: int) -> None:
        if channel in self.dims_ and self.dims_[channel] != d:
            raise GalError(f"channel {channel!r} has {self.dims_[channel]}-dimensional features in "
                           f"this bank, got {d}")
        self.dims_[channel] = d
        for n in [n for n in self._pending if self.channel_of_[n] == channel]:
            self._materialise(n)

    def parameters(self) -> list[torch.Tensor]:
        """The leaf tensors (weight, bias of each classifier, in ``names`` order)."""
        out = []
        for n in self.names_:
            if n in self.weight_:
                out += [self.weight_[n], self.bias_[n]]
        return out

    def named_parameters(self) -> dict[str, torch.Tensor]:
        """``{"red.weight": ..., "red.bias": ...}``: the same leaves as :meth:`parameters`."""
        out = {}
        for n in self.names_:
            if n in self.weight_:
                out[f"{n}.weight"] = self.weight_[n]
                out[f"{n}.bias"] = self.bias_[n]
        return out

    # ------------------------------------------------------------------ prediction
    def _standardise(self, channel: str, x: Any) -> torch.Tensor:
        """``(x - mean) / std`` of ``channel`` (as ``self.dtype``). Kept per feature tensor: the
        learner passes each scene's tensors again and again, and the result depends only on
        the tensor's values (its identity and ``_version``, which in-place changes bump) and
        on the channel's statistics (their identity: :meth:`fit` replaces them)."""
        if not isinstance(x, torch.Tensor) or x.requires_grad:
            return self._standardise_now(channel, x)
        key = (channel, id(x))
        hit = self._standardised.get(key)
        stats = (self.mean_.get(channel), self.std_.get(channel))
        if (hit is not None and hit[0] is x and hit[1] == x._version and hit[2][0] is stats[0]
                and hit[2][1] is stats[1] and self.dims_.get(channel) == x.shape[-1]):
            return hit[3]
        out = self._standardise_now(channel, x)
        if len(self._standardised) >= 1024:   # about 8 MB of paper-sized scenes at most
            self._standardised.clear()
        self._standardised[key] = (x, x._version, (self.mean_.get(channel), self.std_.get(channel)), out)
        return out

    def _standardise_now(self, channel: str, x: Any) -> torch.Tensor:
        x = self._as_features(channel, x, self.dtype)
        self._set_dim(channel, int(x.shape[1]))
        return self.standardise(channel, x)

    def standardise(self, channel: str, x: Any, dtype: torch.dtype | None = None) -> torch.Tensor:
        """Features ``x`` of ``channel`` (``(objects, dims)``) as this bank's classifiers see them:
        ``(x - mean) / std`` with the channel's statistics from :meth:`fit`, ``x`` unchanged where
        the channel has none yet. As ``dtype`` (the bank's by default).

        For code that fits or scores a classifier on features outside :meth:`logits` (the
        M-steps that keep a labelled set, e.g. ``ReplaySGD``): it keeps no cache and changes
        nothing in the bank. A width other than the channel's known one is an error."""
        dtype = self.dtype if dtype is None else dtype
        x = self._as_features(channel, x, dtype)
        known = self.dims_.get(channel)
        if known is not None and known != x.shape[1]:
            raise GalError(f"channel {channel!r} has {known}-dimensional features in this bank, "
                           f"got {x.shape[1]}")
        if channel in self.mean_:
            x = (x - self.mean_[channel].to(dtype)) / self.std_[channel].to(dtype)
        return x

    @staticmethod
    def _as_features(channel: str, x: Any, dtype: torch.dtype) -> torch.Tensor:
        x = torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x).to(dtype)
        if x.ndim != 2:
            raise GalError(f"{channel!r} features should be (objects, dims), got shape {tuple(x.shape)}")
        return x

    def logits(self, features: Mapping[str, Any], names: Sequence[str]) -> torch.Tensor:
        """``(|O|, K)`` logits ``theta_c . phi(o)`` of classifiers ``names`` on the objects whose
        per-channel features (``(|O|, D_channel)`` arrays or tensors) are given.

        One autograd node for the whole bank (:class:`_BankLogits`): its backward gives each
        classifier's own weight and bias tensor the gradient that the per-channel
        ``x @ W.T + b`` of stacked weights would (``W.T``'s gradient as autograd forms it,
        ``g.T @ x``, one row per classifier)."""
        return self._logits(features, names, keep=True)

    def _logits(self, features: Mapping[str, Any], names: Sequence[str], keep: bool) -> torch.Tensor:
        names = tuple(names)
        layout = self._layouts.get(names)
        if layout is None:
            unknown = [n for n in names if n not in self.channel_of_]
            if unknown:
                raise GalError(f"no classifier(s) {unknown} in the bank")
            layout = _Layout(names, self.channel_of_)
            if len(self._layouts) >= 4096:
                self._layouts.clear()
            self._layouts[names] = layout
        if not names:
            any_x = next(iter(features.values()))
            return torch.zeros((len(any_x), 0), dtype=self.dtype)
        xs, params = [], []
        for ch, group, cols, _ in layout.groups:
            if ch not in features:
                raise GalError(f"classifier(s) {list(group)} need {ch!r} features")
            x = self._standardise(ch, features[ch]) if keep else self._standardise_now(ch, features[ch])
            if xs and x.shape[0] != xs[0].shape[0]:
                raise GalError(f"channels give different numbers of objects ({xs[0].shape[0]} and {x.shape[0]})")
            xs.append(x)
            for n in group:
                params += (self.weight_[n], self.bias_[n])
        if not torch.is_grad_enabled():   # evaluation: the same values, no autograd node
            return _bank_forward(layout, xs, params)
        return _BankLogits.apply(layout, xs, *params)

    def probs(self, features: Mapping[str, Any], names: Sequence[str]) -> torch.Tensor:
        return torch.sigmoid(self.logits(features, names))

    def relation_logits(self, pair_features: Any, names: Sequence[str],
                        channel: str = "relation") -> torch.Tensor:
        """``(|O|, |O|, R)`` logits ``theta_r . psi(o1, o2)`` of the relation classifiers
        ``names`` (bound to the pair channel ``channel``) on every ordered pair, from pair
        features ``(|O|, |O|, D)`` (:mod:`gal_ppl.perception.relations`). The same logistic
        regression as :meth:`logits`, one row per ordered pair; the diagonal is computed and
        unused. On an antisymmetric channel (log ratios, ``ANTISYMMETRIC_PAIR_CHANNELS``) the
        logit is ``(s(o1,o2) - s(o2,o1)) / 2`` of that score ``s``: ``theta_r . psi(o1, o2)``
        without the bias, so ``P(r(o1,o2)) = 1 - P(r(o2,o1))``."""
        x = pair_features if isinstance(pair_features, torch.Tensor) else torch.as_tensor(np.asarray(pair_features))
        if x.ndim != 3 or x.shape[0] != x.shape[1]:
            raise GalError(f"pair features should be (objects, objects, dims), got shape {tuple(x.shape)}")
        wrong = [n for n in names if n in self.channel_of_ and self.channel_of_[n] != channel]
        if wrong:
            raise GalError(f"classifier(s) {wrong} are not on the pair channel {channel!r}")
        m = x.shape[0]
        if not names:
            return torch.zeros((m, m, 0), dtype=self.dtype)
        out = self._logits({channel: x.reshape(m * m, x.shape[2])}, names, keep=False).reshape(m, m, len(names))
        if channel in ANTISYMMETRIC_PAIR_CHANNELS:
            out = (out - out.transpose(0, 1)) / 2
        return out

    # ------------------------------------------------------------------ supervised training
    def fit(self, labelled: Mapping[str, tuple[Any, Any]], channel_of: Mapping[str, str] | None = None,
            l2: float | None = None, seed: int | None = None, max_iter: int | None = None) -> ClassifierBank:
        """Train classifiers from ``{name: (X (n, D), y (n,) in {0, 1})}`` by L2-regularised
        logistic regression (full-batch L-BFGS, deterministic; ``seed`` is accepted for
        interface symmetry, nothing here is random).

        The hyperparameters are the constructor's (``ClassifierBank(l2=..., max_iter=...)``,
        or :meth:`set_params`); ``l2`` / ``max_iter`` / ``seed`` given here still override them
        for this call, with a :class:`DeprecationWarning` (fit takes data).

        Minimises ``mean_i BCE(sigmoid(w . x_i + b), y_i) + l2/2 ||w||^2`` on standardised ``x``
        and keeps each classifier's ``exemplars_``. Names not yet in the bank are added on
        ``channel_of[name]``. A channel's standardisation (spreads floored,
        :func:`floored_std`) is (re)fitted from this call's features when it has none yet or
        when this call trains every classifier of the channel; otherwise the existing one is
        kept.
        """
        given = [k for k, v in (("l2", l2), ("seed", seed), ("max_iter", max_iter)) if v is not None]
        if given:
            warnings.warn(f"ClassifierBank.fit({', '.join(f'{k}=' for k in given)}...) is deprecated: fit "
                          "takes data; give hyperparameters to ClassifierBank(...) or set_params",
                          DeprecationWarning, stacklevel=2)
        l2 = self.l2 if l2 is None else l2
        max_iter = self.max_iter if max_iter is None else max_iter
        channel_of = dict(channel_of or {})
        for n in labelled:
            if n not in self.channel_of_:
                if n not in channel_of:
                    raise GalError(f"classifier {n!r} is not in the bank and has no channel given")
                self.add(n, channel_of[n])
        for ch in sorted({self.channel_of_[n] for n in labelled}):
            mine = [n for n in labelled if self.channel_of_[n] == ch]
            xs = [np.asarray(labelled[n][0], dtype=np.float64) for n in mine]
            for n, x in zip(mine, xs):
                if x.ndim != 2 or len(x) != len(np.asarray(labelled[n][1])) or len(x) == 0:
                    raise GalError(f"training set of {n!r}: X should be (n, D) with n labels, got "
                                   f"{x.shape} and {np.asarray(labelled[n][1]).shape}")
            self._set_dim(ch, xs[0].shape[1])
            if ch not in self.mean_ or set(mine) >= {n for n in self.names_ if self.channel_of_[n] == ch}:
                allx = np.unique(np.concatenate(xs), axis=0)
                self.mean_[ch] = torch.tensor(allx.mean(axis=0), dtype=self.dtype)
                self.std_[ch] = torch.tensor(floored_std(allx.std(axis=0)), dtype=self.dtype)
            for n, x in zip(mine, xs):
                ex = _exemplars(x, np.asarray(labelled[n][1], dtype=np.float64))
                if ex is not None:
                    self.exemplars_[n] = ex
                else:
                    self.exemplars_.pop(n, None)
                y = torch.as_tensor(np.asarray(labelled[n][1], dtype=np.float64), dtype=self.dtype)
                self._fit_one(n, self._standardise(ch, x), y, l2, max_iter)
        return self

    def _fit_one(self, name: str, x: torch.Tensor, y: torch.Tensor, l2: float, max_iter: int) -> None:
        w = torch.zeros(x.shape[1], dtype=self.dtype, requires_grad=True)
        b = torch.zeros((), dtype=self.dtype, requires_grad=True)
        opt = LBFGS([w, b], lr=1.0, max_iter=max_iter, tolerance_grad=1e-9,
                                tolerance_change=1e-12, history_size=20, line_search_fn="strong_wolfe")

        def closure():
            opt.zero_grad()
            loss = torch.nn.functional.binary_cross_entropy_with_logits(x @ w + b, y) + 0.5 * l2 * (w @ w)
            loss.backward()
            return loss

        opt.step(closure)
        with torch.no_grad():
            self.weight_[name] = w.detach().clone().requires_grad_(True)
            self.bias_[name] = b.detach().clone().requires_grad_(True)

    # ------------------------------------------------------------------ persistence
    def save(self, path: str | Path) -> Path:
        """Write the bank alone: ``path`` (JSON) and ``path.with_suffix('.pt')`` (tensors), both
        atomically (:func:`gal_ppl.perception.bank_io.save_bank`). A model folder keeps the
        bank's numbers in its own tensor file instead (:mod:`gal_ppl.model_files`)."""
        return save_bank(self, path)

    @classmethod
    def load(cls, path: str | Path) -> ClassifierBank:
        """Read a bank written by :meth:`save`; :class:`DataError` names the file on any damage."""
        return load_bank(cls, path)
