"""The joint model's parameters as leaves of Pyro's param store: their names, and how the model
is a view of them.

The learned quantities of Matuszek et al. (2012) are the parser's log-linear weights ``θ``
(``P(z | x) ∝ exp θ·φ(x, z)``) and the classifier bank's logistic weights ``β_c``
(``P(w[o, c] = 1 | o) = σ(β_c·φ(o) + b_c)``). :func:`register_parameters` puts them in Pyro's
param store as a handful of leaves, one per kind and feature channel::

    parser.weights                      θ (the parser's own tensor, the same object)
    bank[<channel>].weight              (K_ch, D_ch): the β_c of the channel's classifiers,
                                        one row each, in the bank's ``names`` order
    bank[<channel>].bias                (K_ch,): their b_c

and points the bank at the store: while registered, ``bank.weight[c]`` and ``bank.bias[c]``
are views of row ``k`` of the channel's stacked leaves (autograd views, so a gradient through
a classifier's own tensor reaches the stacked leaf, and an in-place write under
``torch.no_grad()``, e.g. an M-step's ``copy_``, writes the store). :func:`release_parameters`
turns the rows back into leaf tensors that still share the stacked leaves' memory: the model
outside a run is a set of ordinary leaves (copied, differentiated, optimised as before) and
still a view of the store, so that a change made through the store (``pyro.param(...)`` under
``torch.no_grad()``) is what the model predicts with. The leaves a model was last registered
with are kept in ``model.param_leaves``; registering again (in another scope, or after a
save or a load) takes those very tensors when the bank's rows still share their memory, and
stacks a channel anew only when its classifiers changed (added, refitted, replaced).

:func:`parameter_state` is the same map without touching any store: what
:meth:`gal_ppl.joint.JointModel.save` writes to the model folder's tensor file, name for name
(see :mod:`gal_ppl.model_files`); :meth:`~gal_ppl.joint.JointModel.load` reads that file into
the store. Pyro's store is one namespace per process: the last model registered or loaded
owns these names (``with pyro.get_param_store().scope(): ...`` keeps models apart, as the
online learner does).
"""

from __future__ import annotations

from typing import Any

import torch

__all__ = ["PARSER_PARAM", "StackedRows", "bank_param_names", "channel_of_param", "channel_rows", "holds_leaves",
           "in_store",
           "parameter_names", "parameter_state", "register_parameters", "release_parameters", "stacked_rows"]

PARSER_PARAM = "parser.weights"


def bank_param_names(channel: str) -> tuple[str, str]:
    """The param-store names of a channel's stacked classifier weights and biases."""
    return f"bank[{channel}].weight", f"bank[{channel}].bias"


def channel_of_param(name: str) -> tuple[str, str] | None:
    """``"bank[color].weight"`` -> ``("color", "weight")``; None for any other name."""
    if not name.startswith("bank["):
        return None
    body, _, kind = name[len("bank["):].rpartition("].")
    return (body, kind) if body and kind in ("weight", "bias") else None


def channel_rows(bank: Any) -> dict[str, list[str]]:
    """The bank's materialised classifiers per channel, in ``names`` order (the stacked rows)."""
    rows: dict[str, list[str]] = {}
    for c in bank.names:
        if c in bank.weight:
            rows.setdefault(bank.channel_of[c], []).append(c)
    return rows


def stacked_rows(model: Any, name: str) -> list[str] | None:
    """The classifiers whose parameters are the rows of the stacked leaf ``name``, in row
    order; None when ``name`` is not a stacked leaf (θ)."""
    ch = channel_of_param(name)
    if ch is None:
        return None
    return channel_rows(model.bank).get(ch[0], [])


class StackedRows:
    """:func:`stacked_rows` of one model as a callable, recomputed only when the bank's
    classifiers change (asked once per stacked leaf per update by the M-step dispatch)."""

    def __init__(self, model: Any):
        self.model = model
        self._key: tuple | None = None
        self._rows: dict[str, list[str]] = {}

    def channels(self) -> dict[str, list[str]]:
        """Channel -> the classifiers of its stacked rows, in row order."""
        bank = self.model.bank
        key = (tuple(bank.names), len(bank.weight))
        if key != self._key:
            self._rows, self._key = channel_rows(bank), key
        return self._rows

    def __call__(self, name: str) -> list[str] | None:
        ch = channel_of_param(name)
        return None if ch is None else self.channels().get(ch[0], [])


def parameter_names(model: Any) -> list[str]:
    """The param-store names of ``model``'s learned tensors (see the module docstring)."""
    out = [PARSER_PARAM]
    for ch in channel_rows(model.bank):
        out += list(bank_param_names(ch))
    return out


def _rows_share(bank: Any, names: list[str], w: Any, b: Any) -> bool:
    """Whether the bank's rows of ``names`` lie in the memory of the stacked ``w``, ``b`` (row
    ``k`` at ``w[k]``, ``b[k]``), as views of them or leaves sharing their memory."""
    if not (isinstance(w, torch.Tensor) and isinstance(b, torch.Tensor)) or w.ndim != 2 or b.ndim != 1:
        return False
    if w.shape[0] != len(names) or b.shape[0] != len(names) or not w.is_contiguous():
        return False
    for k, c in enumerate(names):
        wc, bc = bank.weight[c], bank.bias[c]
        if (wc.dtype != w.dtype or bc.dtype != b.dtype or tuple(wc.shape) != tuple(w.shape[1:])
                or (wc.numel() and wc.stride() != (1,)) or wc.data_ptr() != w[k].data_ptr()
                or bc.data_ptr() != b[k].data_ptr()):
            return False
    return True


def _own_leaves(model: Any, store: Any, ch: str, names: list[str]) -> tuple[torch.Tensor, torch.Tensor] | None:
    """The stacked leaves of ``ch`` that the bank's rows already lie in: the store's, else
    those the model was last registered or loaded with; None when the rows lie in neither."""
    wname, bname = bank_param_names(ch)
    candidates = [getattr(model, "param_leaves", None) or {}]
    if store is not None and wname in store and bname in store:
        candidates.insert(0, {wname: store.get_param(wname), bname: store.get_param(bname)})
    for leaves in candidates:
        w, b = leaves.get(wname), leaves.get(bname)
        if w is not None and b is not None and _rows_share(model.bank, names, w, b):
            return w, b
    return None


def _stacked(model: Any, store: Any) -> list[tuple[list[str], torch.Tensor, torch.Tensor]]:
    """Per channel: its classifiers and the stacked leaves their rows lie in (the store's,
    else ``model.param_leaves``), or a stacked copy of the rows' current values."""
    bank = model.bank
    out = []
    for ch, names in channel_rows(bank).items():
        found = _own_leaves(model, store, ch, names)
        if found is None:
            with torch.no_grad():
                found = (torch.stack([bank.weight[c].detach() for c in names]),
                         torch.stack([bank.bias[c].detach().reshape(()) for c in names]))
        out.append((names, *found))
    return out


def parameter_state(model: Any) -> dict[str, torch.Tensor]:
    """``{name: tensor}`` of ``model``'s parameters as :func:`register_parameters` would put
    them in the store, without touching one: ``θ``, and per channel the stacked leaves its
    rows lie in (or, when they lie in none, a stacked copy of the rows' current values)."""
    out: dict[str, torch.Tensor] = {PARSER_PARAM: model.parser.weights}
    for names, w, b in _stacked(model, None):
        wname, bname = bank_param_names(model.bank.channel_of[names[0]])
        out[wname], out[bname] = w, b
    return out


def _put(store: Any, name: str, value: torch.Tensor) -> None:
    """``store[name] = value``, the old tensor of that name forgotten first (the store's
    reverse map keeps a replaced tensor alive otherwise); the store must hold ``value`` itself
    (an unconstrained parameter: Pyro keeps the object), or a step would not reach the model."""
    if name in store:
        if store.get_param(name) is value:
            return
        del store[name]
    store[name] = value
    if store.get_param(name) is not value:
        raise RuntimeError(f"the param store copied {name}; its steps would not reach the model")


def register_parameters(model: Any) -> None:
    """Put ``model``'s parameters into Pyro's param store: ``θ`` as it is, the classifiers
    stacked per channel, the bank's tensors becoming views of the stacked rows (see the
    module docstring). A channel whose rows already lie in stacked leaves (the store's, or
    ``model.param_leaves``) registers those leaves; no copy is made.

    Call it again after the model grows (new lexemes or classifiers): a tensor that was
    replaced (the parser's weight vector grows by concatenation, a classifier was added or
    refitted) is registered anew, its channel restacked from the bank's current values.
    """
    import pyro  # noqa: PLC0415  pyro is imported only when a story runs

    store = pyro.get_param_store()
    theta = model.parser.weights
    if PARSER_PARAM not in store or store.get_param(PARSER_PARAM) is not theta:
        theta.requires_grad_(True)
        _put(store, PARSER_PARAM, theta)
    leaves = {PARSER_PARAM: theta}
    bank = model.bank
    for names, w, b in _stacked(model, store):
        wname, bname = bank_param_names(bank.channel_of[names[0]])
        leaves[wname], leaves[bname] = w, b
        _put(store, wname, w)
        _put(store, bname, b)
        if all(bank.weight[c].grad_fn is not None and bank.bias[c].grad_fn is not None for c in names):
            continue   # autograd views already (registered before, in this or another scope)
        w.requires_grad_(True)
        b.requires_grad_(True)
        for k, c in enumerate(names):
            bank.weight[c], bank.bias[c] = w[k], b[k]
    if hasattr(model, "param_leaves"):
        model.param_leaves = leaves


def release_parameters(model: Any) -> None:
    """Make the bank's rows leaf tensors again (sharing the stacked leaves' memory), so that
    the model outside a run is a set of ordinary leaves (copied, saved, differentiated as
    before)."""
    bank = model.bank
    for c in list(bank.weight):
        w, b = bank.weight[c], bank.bias[c]
        if not w.is_leaf:
            bank.weight[c] = w.detach().requires_grad_(True)
        if not b.is_leaf:
            bank.bias[c] = b.detach().requires_grad_(True)


def holds_leaves(model: Any) -> bool:
    """Whether Pyro's param store holds the leaves ``model`` was last registered or loaded
    with (``model.param_leaves``), whether or not the model has grown since."""
    import pyro  # noqa: PLC0415  pyro is imported only when a story runs

    store = pyro.get_param_store()
    leaves = getattr(model, "param_leaves", None) or {}
    return bool(leaves) and all(n in store and store.get_param(n) is t for n, t in leaves.items())


def in_store(model: Any) -> bool:
    """Whether Pyro's param store holds ``model``'s parameters now (``θ`` itself and the
    stacked leaves its rows lie in, every channel's)."""
    import pyro  # noqa: PLC0415  pyro is imported only when a story runs

    store = pyro.get_param_store()
    if PARSER_PARAM not in store or store.get_param(PARSER_PARAM) is not model.parser.weights:
        return False
    for ch, names in channel_rows(model.bank).items():
        wname, bname = bank_param_names(ch)
        if wname not in store or bname not in store or not _rows_share(
                model.bank, names, store.get_param(wname), store.get_param(bname)):
            return False
    return True
