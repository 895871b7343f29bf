"""The online EM learner of the paper (Section 4.2) as a Pyro training loop.

Per minibatch of ``B`` training examples ``(x, O, G)`` (``batch_size``; ``B = 1`` is the
paper's per-example online EM), one ``SVI.step`` (:class:`~.mstep.EMSVI`): the model is
:class:`~gal_ppl.models.program.JointProgram` (reads ``θ`` and the classifier weights from
Pyro's param store, builds the beams and logits), or, under the default closed-form
E-step, :class:`~.batched.BatchedProgram` (the same, as one padded tensor program for the
minibatch, one lesson included), the guide :class:`~.guide.EMGuide` (the
**E-step**: any inference strategy's posterior over ``(z, w)`` given ``G``), the loss
:class:`~.guide.EMLoss` (a ``pyro.infer.ELBO``: the **M-step** objective
``-Σ_b E_q[log P(z|x_b) + log P(w|O_b)]``) and the M-steps (:mod:`~.mstep`; by default
:class:`~.mstep.ScheduledSGD`, ``pyro.optim`` over a ``torch.optim`` SGD with the paper's
schedule). Minibatching is stepwise EM (Liang & Klein 2009): the gradient is the sum over the
minibatch at the parameters of its start (docs/model.md, "Minibatches"). For an
exact E-step the step direction is the gradient of ``log P(G | x, O)``, which by Fisher's
identity equals the paper's expected gradients, eqs. (8) and (9)::

    ∂/∂θ      = E_{P(z | x, O, G)}[φ(x, z)] − E_{P(z | x)}[φ(x, z)]
    ∂/∂θ_c    = Σ_o (E_{P(w | x, O, G)}[w_oc] − P(w_oc = 1 | o)) φ(o)

For a sampling strategy (MC-SAT) ``q`` is the empirical distribution of its samples: Monte
Carlo EM with the same M-step. Examples that no strategy can answer (``UnsupportedProblem``),
with ``P(G|x,O) = 0`` or an empty beam are skipped and counted, never stepped on.

New words: before training, ``k`` new classifiers per channel (``NEW0, NEW1, ...``) join the
bank, each with a new logical constant; every word of the training sentences that the
parser does not know (that no supervised sentence contained: :meth:`Parser.vocabulary`)
gets lexemes pairing it with each new constant, with each existing lexeme's constants, and
with nothing; their weights start at 0.

Schedule: an update whose minibatch starts after ``t`` examples stepped on (counted from 0
over all passes) has the learning rate ``α_t = α_0 / (1 + c·t)`` with ``α_0 = 0.1`` and
``c = 1e-5``, the decay used by the UBL/SPF learners the paper builds on. The order of pass
``k`` is a permutation drawn from ``numpy.random.default_rng([seed, k])``, cut into
minibatches of ``B`` consecutive examples (the last of a pass smaller), so a resumed run
(checkpoints are written at the end of a pass) repeats an uninterrupted one.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
import pyro
import torch
from tqdm import tqdm

from gal_ppl.ccg.parser import tokenize  # the parser's own words: "unknown" means unknown to it
from gal_ppl.data.files import read_json
from gal_ppl.data.model import CHANNELS, Dataset, Example
from gal_ppl.estimator import Estimator, learned_alias, renamed_argument
from gal_ppl.joint import JointModel, scene_features
from gal_ppl.learning.batched import BatchedProgram
from gal_ppl.learning.guide import EMGuide, EMLoss, is_closed_form
from gal_ppl.learning.mstep import EMSVI, MStep, MStepOptim, check_msteps
from gal_ppl.models.program import JointProgram, Lesson, StackedRows, register_parameters, release_parameters
from gal_ppl.params import holds_leaves

DEFAULT_BATCH_SIZE = 1   # OnlineEM's: the paper's per-example online EM (and gal serve's lessons)
# gal train's and gal experiment paper's, picked by measurement (docs/experiments.md, "Minibatch
# online EM" and "2026-12-22, learner"): the largest B of {1, 4, 16, 64} whose Figure 4 Joint F1
# mean stayed within 0.01 of B = 1's (16: 0.895 against 0.897 over 10 runs; 64: 0.825)
PROTOCOL_BATCH_SIZE = 16
# gal demo's (its protocol shortened to 3 passes): with B = 16 its Joint F1 fell to 0.86 +- 0.03
# against 0.88 +- 0.01 at B = 4 (docs/experiments.md, "2026-12-22, learner"; remeasured in
# section (23): 0.889 +- 0.018 at B = 16 against 0.902 +- 0.009), so it keeps 4; B = 8 and 6 were
# tried for speed on validation data (gal generate --seed 1 and 2, the demo's settings, 10 runs,
# section (70)): seed 1 0.842 (8) and 0.846 (6) against 0.863 at 4, more than 0.01 short, so still 4
DEMO_BATCH_SIZE = 4
DEFAULT_NEW_CLASSIFIERS: Mapping[str, int] = MappingProxyType({"color": 3, "shape": 3})


@dataclass
class PassStats:
    """What happened in one pass over the training data."""

    index: int
    updates: int = 0
    skipped_inconsistent: int = 0   # no logical form of the beam can produce G: P(G|x,O) = 0
    skipped_empty: int = 0          # empty beam
    skipped_unsupported: int = 0    # the E-step cannot answer this problem (UnsupportedProblem)
    skipped_unconverged: int = 0    # a sampling E-step whose diagnostics failed (not converged)
    mean_log_likelihood: float = float("nan")
    seconds: float = 0.0


def new_classifier_counts(model: JointModel, unknown: Sequence[str], spec: Any,
                          cap: int = 12) -> dict[str, int]:
    """How many ``NEW`` classifiers each channel gets.

    ``spec`` is a mapping channel -> count, or ``"auto"``: every channel of the bank gets one
    new classifier per unknown word (at most ``cap``), so that distinct new words never have
    to share a classifier (a new word's channel is not known before learning, so each
    channel must have room for all of them).
    """
    if isinstance(spec, str):
        if spec != "auto":
            raise ValueError(f"new_classifiers must be a mapping channel -> count or 'auto', got {spec!r}")
        k = min(max(1, len(unknown)), int(cap)) if unknown else 0
        return {ch: k for ch in sorted(set(model.bank.channels))}
    counts = {}
    for ch, n in dict(spec).items():
        if isinstance(n, bool) or not isinstance(n, int) or n < 0:
            raise ValueError(f"new_classifiers[{ch!r}] must be a count >= 0, got {n!r}")
        counts[ch] = n
    return counts


def add_new_words(model: JointModel, sentences: Sequence[str], per_channel: Mapping[str, int] | str,
                  seed: int = 0, init_scale: float = 0.01, phrases: int = 1,
                  pair_channels: Sequence[str] = ("relation",)) -> dict[str, Any]:
    """Add ``NEW0..`` classifiers and constants, and lexemes for every unknown word.

    ``per_channel``: channel -> number of new classifiers, or ``"auto"``
    (:func:`new_classifier_counts`). ``phrases`` > 1 also pairs every run of 2..``phrases``
    consecutive tokens with an unknown word in it with each new constant (a multi-word name
    such as "next to" learns one meaning, instead of its words sharing one). New classifiers
    get small seeded random weights: with
    all of them at exactly zero every new classifier would receive the same gradient and
    they could never come apart. ``pair_channels``: the data set's pair channels (their new
    classifiers are relations). Returns what was added.
    """
    parser, bank = model.parser, model.bank
    # "unknown" = new since the supervised start (the paper's "words new since
    # initialisation"): a word the labelled data showed and the parser learned to skip
    # already has its meaning (nothing) and gets no new lexemes
    known = parser.vocabulary()
    existing = sorted({consts for (_, consts) in parser.lexeme_weights() if consts})
    unknown = sorted({t for s in sentences for t in tokenize(s)} - known)
    per_channel = new_classifier_counts(model, unknown, per_channel)
    gen = torch.Generator().manual_seed(int(seed))
    new_constants: list[str] = []
    i = 0
    for channel in list(CHANNELS) + [c for c in per_channel if c not in CHANNELS]:  # e.g. "relation"
        for _ in range(int(per_channel.get(channel, 0))):
            while f"NEW{i}" in bank.names:
                i += 1
            name = f"NEW{i}"
            # a new relation (on a pair channel) is a binary predicate to the parser
            parser.add_constant(name, "relation" if channel in pair_channels else channel)
            bank.add(name, channel, init_scale=init_scale, generator=gen)
            new_constants.append(name)
            i += 1
    added = 0
    for word in unknown:
        for c in new_constants:
            parser.add_lexeme((word,), (c,))
            added += 1
        for consts in existing:
            parser.add_lexeme((word,), tuple(consts))
            added += 1
        parser.add_lexeme((word,), ())
        added += 1
    # multi-word phrases ("next to", "in back of"): every run of 2..phrases consecutive tokens
    # that contains an unknown word may name one new constant as a whole
    phrases_added = set()
    if phrases > 1 and new_constants:
        unk = set(unknown)
        for s in sentences:
            toks = tokenize(s)
            for n in range(2, int(phrases) + 1):
                for i in range(len(toks) - n + 1):
                    gram = tuple(toks[i:i + n])
                    if gram in phrases_added or not unk.intersection(gram):
                        continue
                    phrases_added.add(gram)
                    for c in new_constants:
                        parser.add_lexeme(gram, (c,))
                        added += 1
    return {"new_constants": new_constants, "unknown_words": unknown, "lexemes_added": added,
            "phrases": sorted(" ".join(g) for g in phrases_added)}


def _jsonable(value: Any) -> Any:
    """A hyperparameter as JSON: numbers, strings, None, lists and string-keyed mappings as
    they are, a path as a string, a function by its qualified name, anything else by its repr."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if isinstance(value, Path):
        return str(value)
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if callable(value) and hasattr(value, "__qualname__"):
        return f"{getattr(value, '__module__', '')}.{value.__qualname__}"
    return repr(value)


def _pair_channels(data: Dataset) -> tuple[str, ...]:
    pairs = getattr(data, "pair_channels", None)
    return tuple(pairs()) + ("relation",) if callable(pairs) else ("relation",)


class OnlineEM(Estimator):
    """The paper's online EM learner: one ``pyro.infer.SVI`` step per minibatch of lessons.

    An estimator of the library's contract (:mod:`gal_ppl.estimator`, scikit-learn's): the
    constructor's arguments are hyperparameters, stored as given (:meth:`get_params`,
    :meth:`set_params`; ``type(learner)(**learner.get_params())`` is an unfitted copy), checked
    when :meth:`fit` runs; ``fit`` takes data and learns in place on the :class:`JointModel`;
    what a run learns ends in ``_``: ``history_`` (one :class:`PassStats` a pass),
    ``new_words_`` (what :func:`add_new_words` added) and ``msteps_`` (the M-steps, with their
    state). The configuration written to a checkpoint (:meth:`config`) is ``get_params``.
    ``lr`` is the old name of ``learning_rate`` (accepted, with a :class:`DeprecationWarning`).

    ``inference`` is the E-step: a strategy name with options (``"exact"``, ``"enum"``,
    ``"mcsat:num_samples=100"``), a strategy object or an :class:`EMGuide`. ``fisher``: see
    :class:`EMLoss`. ``batch_size`` (``B``): lessons per update (minibatch online EM, see the
    module docstring); ``B = 1`` is the paper's per-example online EM. ``warmup_passes``: the
    first passes of a run (counted from pass 0, so a resumed run repeats them as it was) update
    in minibatches of ``warmup_batch_size`` lessons (default 1: per lesson, the per-example
    updates of the paper; never more than ``batch_size``), while the new constants are still
    undecided; the minibatch's speed after. ``msteps``: M-steps
    (:mod:`gal_ppl.learning.mstep`) that own some parameters, tried in order; a
    :class:`~gal_ppl.learning.mstep.ScheduledSGD` with ``learning_rate`` and ``decay`` owns the
    rest. ``new_classifiers``: new classifiers per channel before training (None: 3 colour and
    3 shape ones, :data:`DEFAULT_NEW_CLASSIFIERS`; ``"auto"``: see
    :func:`new_classifier_counts`).

    Example::

        learner = OnlineEM(inference="exact", passes=10, seed=0, batch_size=16)
        learner.fit(model, train_dataset)
    """

    _renamed = MappingProxyType({"lr": "learning_rate"})
    #: the old name of :attr:`learning_rate` (reads and writes it)
    lr = learned_alias("learning_rate", "The old name of :attr:`learning_rate`.")

    def __init__(self, inference: Any = "exact", passes: int = 10, learning_rate: float = 0.1,
                 decay: float = 1e-5, beam: int | None = None, seed: int = 0,
                 new_classifiers: dict[str, int] | str | None = None, init_scale: float = 0.01,
                 add_words: bool = True, progress: bool = True, checkpoint: str | Path | None = None,
                 callback: Callable[[int, JointModel, PassStats], None] | None = None,
                 fisher: bool = True, phrases: int = 1, batch_size: int = DEFAULT_BATCH_SIZE,
                 msteps: Sequence[MStep] | None = None, lr: float | None = None, warmup_passes: int = 0,
                 warmup_batch_size: int = 1):
        if lr is not None:
            renamed_argument("OnlineEM", "lr", "learning_rate")
            learning_rate = lr
        self.inference = inference
        self.passes = passes
        self.learning_rate = learning_rate
        self.decay = decay
        self.beam = beam
        self.seed = seed
        self.new_classifiers = new_classifiers
        self.init_scale = init_scale
        self.add_words = add_words
        self.progress = progress
        self.checkpoint = checkpoint
        self.callback = callback
        self.fisher = fisher
        self.phrases = phrases
        self.batch_size = batch_size
        self.msteps = msteps
        self.warmup_passes = warmup_passes
        self.warmup_batch_size = warmup_batch_size

    def config(self) -> dict[str, Any]:
        """``get_params()`` as JSON (what a checkpoint's ``learner.json`` and the model's
        ``config["training"]`` record): an object (strategy, M-step, callback) by its repr or
        name, a path as a string; ``schedule`` says how the learning rate moves."""
        out: dict[str, Any] = {}
        for name, value in self.get_params(deep=False).items():
            out[name] = _jsonable(value)
        if not isinstance(self.inference, str):
            out["inference"] = type(self.inference).__name__
        out["schedule"] = ("lr_t = learning_rate / (1 + decay * t), t = examples stepped on; "
                           "a minibatch steps on the sum of its examples' gradients")
        return out

    def _new_classifiers(self) -> Mapping[str, int] | str:
        return DEFAULT_NEW_CLASSIFIERS if self.new_classifiers is None else self.new_classifiers

    # ------------------------------------------------------------------ the Pyro pieces
    def _check(self) -> None:
        for name in ("learning_rate", "decay", "init_scale"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise ValueError(f"OnlineEM {name} must be a finite number, got {v!r}")
        if self.learning_rate <= 0 or self.decay < 0:
            raise ValueError(f"OnlineEM needs learning_rate > 0 and decay >= 0, got "
                             f"{self.learning_rate!r}, {self.decay!r}")
        if isinstance(self.phrases, bool) or not isinstance(self.phrases, int) or not 1 <= self.phrases <= 4:
            raise ValueError(f"OnlineEM phrases must be 1..4 (longest new multi-word name), got {self.phrases!r}")
        if not isinstance(self.passes, int) or isinstance(self.passes, bool) or self.passes < 1:
            raise ValueError(f"OnlineEM passes must be a positive integer, got {self.passes!r}")
        if self.beam is not None and (not isinstance(self.beam, int) or self.beam < 1):
            raise ValueError(f"OnlineEM beam must be a positive integer, got {self.beam!r}")
        b = self.batch_size
        if isinstance(b, bool) or not isinstance(b, int) or not 1 <= b <= 4096:
            raise ValueError(f"OnlineEM batch_size must be an integer in 1..4096, got {b!r}")
        w = self.warmup_passes
        if isinstance(w, bool) or not isinstance(w, int) or w < 0:
            raise ValueError(f"OnlineEM warmup_passes must be an integer >= 0, got {w!r}")
        wb = self.warmup_batch_size
        if isinstance(wb, bool) or not isinstance(wb, int) or not 1 <= wb <= 4096:
            raise ValueError(f"OnlineEM warmup_batch_size must be an integer in 1..4096, got {wb!r}")

    def _msteps(self) -> list[MStep]:
        """The M-steps of this learner, made once (their state lives across runs)."""
        if getattr(self, "msteps_", None) is None:
            self.msteps_ = check_msteps(self.msteps, self.learning_rate, self.decay)
        return self.msteps_

    def make_svi(self, model: JointModel | None = None, start: int = 0, program: Any = None,
                 batch_size: int | None = None):
        """``EMSVI(JointProgram(model), EMGuide(inference), MStepOptim(msteps), EMLoss())`` (a
        ``pyro.infer.SVI``, :class:`~gal_ppl.learning.mstep.EMSVI`);
        ``program`` replaces ``JointProgram(model)`` (any callable reading ``pyro.param``).
        Under the closed-form exact E-step with the Fisher shortcut (and no M-step asking for
        posteriors) every minibatch, one lesson included, goes through
        :class:`~gal_ppl.learning.batched.BatchedProgram`: with the classifiers stacked per
        channel its fixed cost per update is no higher than the per-lesson program's at
        ``B = 1``. ``batch_size`` is accepted for callers of earlier versions; the program no
        longer depends on it."""
        guide = self.inference if isinstance(self.inference, EMGuide) else EMGuide(self.inference)
        loss = EMLoss(fisher=self.fisher)
        optim = MStepOptim(self._msteps(), loss, start=start,
                           rows=None if model is None else StackedRows(model))
        loss.want_records = optim.wants_posterior
        if program is None:
            # the default learner (closed-form exact E-step, Fisher shortcut, no M-step asking
            # for posteriors) scores a minibatch as one padded tensor program
            fast = self.fisher and is_closed_form(guide.strategy) and not optim.wants_posterior
            program = BatchedProgram(model) if fast else JointProgram(model)
        return EMSVI(program, guide, optim, loss)

    def step(self, svi, lesson: Any) -> tuple[str, float | None]:
        """One online EM update on one lesson (``svi.step``): ``("update", log P(G|x,O))`` or
        why it was skipped (``"empty"``, ``"inconsistent"``, ``"unsupported"``,
        ``"unconverged"``), nothing stepped then."""
        return self.step_batch(svi, [lesson])[0]

    def step_batch(self, svi, lessons: Sequence[Any]) -> list[tuple[str, float | None]]:
        """One online EM update on a minibatch (one ``svi.step``): one outcome per lesson."""
        svi.step(list(lessons))
        return list(svi.optim.loss.outcomes_)

    # ------------------------------------------------------------------ passes
    def fit(self, model: JointModel, data: Dataset, examples: Sequence[Example] | None = None,
            start_pass: int = 0) -> OnlineEM:
        """``passes`` passes of online EM over ``examples`` (default: all of ``data``'s),
        after adding new classifiers and lexemes for the words the parser does not know."""
        self._check()
        exs = list(data.examples if examples is None else examples)
        if not exs:
            raise ValueError("no training examples")
        if self.add_words and start_pass == 0:
            self.new_words_ = add_new_words(model, [e.sentence for e in exs], self._new_classifiers(),
                                            seed=self.seed, init_scale=self.init_scale,
                                            phrases=self.phrases, pair_channels=_pair_channels(data))
        else:
            self.new_words_ = getattr(self, "new_words_", {})
        self.history_: list[PassStats] = list(getattr(self, "history_", []))[:start_pass]
        t = sum(s.updates for s in self.history_)
        self._run(model, data, exs, range(start_pass, self.passes), t, batch_size=self.batch_size)
        return self

    def partial_fit(self, model: JointModel, data: Dataset, examples: Sequence[Example],
                    passes: int = 1) -> OnlineEM:
        """``passes`` passes (default one) of updates over ``examples``, each in the given
        order, continuing the schedule, one example an update (``B = 1`` whatever
        ``batch_size`` says: a lesson of ``gal serve`` is taught as the paper's per-example
        online EM). ``partial_fit(..., passes=n)`` gives the same weights and ``history_`` as
        ``n`` calls of ``partial_fit(...)``, in one run: the parameters are registered in the
        param store and released once, the program and its caches made once.

        Words the parser does not know get new lexemes (and, the first time, the
        ``new_classifiers`` of each channel) as in :meth:`fit`; nothing learned is reset.
        For teaching one lesson at a time (``gal serve``).
        """
        self._check()
        if isinstance(passes, bool) or not isinstance(passes, int) or passes < 1:
            raise ValueError(f"OnlineEM.partial_fit passes must be a positive integer, got {passes!r}")
        exs = list(examples)
        self.new_words_ = getattr(self, "new_words_", None) or {}
        known = model.parser.vocabulary() | {w for (ws, _) in model.parser.lexeme_weights() for w in ws}
        fresh = sorted({w for e in exs for w in tokenize(e.sentence)} - known)
        if fresh:
            have_new = any(n.startswith("NEW") for n in model.bank.names)
            added = add_new_words(model, [e.sentence for e in exs],
                                  {} if have_new else self._new_classifiers(),
                                  seed=self.seed, init_scale=self.init_scale, phrases=self.phrases,
                                  pair_channels=_pair_channels(data))
            prev = getattr(self, "new_words_", {}) or {}
            self.new_words_ = {
                "new_constants": list(prev.get("new_constants", [])) + added["new_constants"],
                "unknown_words": sorted(set(prev.get("unknown_words", [])) | set(added["unknown_words"])),
                "lexemes_added": int(prev.get("lexemes_added", 0)) + added["lexemes_added"]}
        self.history_ = list(getattr(self, "history_", []))
        t = sum(s.updates for s in self.history_)
        k = len(self.history_)
        self._run(model, data, exs, range(k, k + passes), t, shuffle=False, batch_size=1)
        return self

    def _run(self, model: JointModel, data: Dataset, exs: list[Example], passes, t: int,
             shuffle: bool = True, batch_size: int = 1) -> None:
        channels = sorted(set(model.bank.channels))
        feats = {sid: scene_features(data.scene(sid), channels) for sid in {e.scene for e in exs}}
        words = list((getattr(self, "new_words_", None) or {}).get("unknown_words", []))
        for m in self._msteps():
            if callable(getattr(m, "bind", None)):
                m.bind(model)
            if callable(getattr(m, "taught", None)):   # an M-step of the new words' lexemes
                m.taught(words)
        # a scope of its own: the store holds this model's tensors and nothing else, and
        # whatever the caller had in it comes back afterwards; when the caller's store held
        # this model's leaves (JointModel.load puts them there), it holds the trained model after
        # (the same leaves, moved in place, or those of a channel that grew)
        published = holds_leaves(model)
        with pyro.get_param_store().scope():
            register_parameters(model)
            try:
                self._passes(model, data, exs, feats, passes, t, shuffle, batch_size)
            finally:
                release_parameters(model)
        if published:
            register_parameters(model)
            release_parameters(model)

    def _passes(self, model: JointModel, data: Dataset, exs: list[Example], feats: dict, passes, t: int,
                shuffle: bool, batch_size: int) -> None:
        """The passes of :meth:`_run`, with the parameters registered."""
        svi = self.make_svi(model, start=t, batch_size=batch_size)
        for k in passes:
            order = (np.random.default_rng([int(self.seed), k]).permutation(len(exs)) if shuffle
                     else np.arange(len(exs)))
            stats = PassStats(index=k)
            lls = []
            t0 = time.perf_counter()
            # minibatches never cross a pass: a pass ends on a (possibly smaller) last batch; the
            # first warmup_passes passes update in minibatches of warmup_batch_size lessons (one by
            # default), never more than batch_size (partial_fit's lessons stay per lesson)
            b = min(self.warmup_batch_size, batch_size) if k < self.warmup_passes else batch_size
            batches = [order[i:i + b] for i in range(0, len(order), b)]
            it = batches
            if self.progress:
                it = tqdm(batches, desc=f"pass {k + 1}/{self.passes}", unit="batch", leave=False)
            for idx in it:
                lessons = []
                for i in idx:
                    ex = exs[int(i)]
                    lessons.append(Lesson(ex.sentence, data.scene(ex.scene), ex.target, feats[ex.scene],
                                          self.beam))
                for outcome, ll in self.step_batch(svi, lessons):
                    if outcome == "update":
                        stats.updates += 1
                        if ll is not None:
                            lls.append(ll)
                    else:
                        setattr(stats, f"skipped_{outcome}", getattr(stats, f"skipped_{outcome}") + 1)
            stats.seconds = time.perf_counter() - t0
            stats.mean_log_likelihood = float(np.mean(lls)) if lls else float("nan")
            for m in self._msteps():   # an M-step acting at a pass's end (refit_mstep.RefitSGD)
                getattr(m, "end_pass", lambda k: None)(k)
            self.history_.append(stats)
            if self.checkpoint is not None:
                self.save_checkpoint(model, self.checkpoint, k + 1)
            if self.callback is not None:
                self.callback(k, model, stats)

    # ------------------------------------------------------------------ checkpoints
    def save_checkpoint(self, model: JointModel, root: str | Path, passes_done: int) -> None:
        """Write the model and the learner's state (``learner.json``) after a pass, as one
        folder that replaces the previous checkpoint whole (:meth:`JointModel.save`)."""
        model.config.setdefault("training", {}).update(self.config())
        model.save(root, extra={"learner.json": {
            "passes_done": passes_done, "config": self.config(),
            "history": [s.__dict__ for s in self.history_], "new_words": self.new_words_,
            "msteps": [m.state_dict() for m in self._msteps()]}})

    @staticmethod
    def load_state(root: str | Path) -> dict[str, Any] | None:
        path = Path(root) / "learner.json"
        if not path.exists():
            return None
        return read_json(path)   # size- and depth-checked, errors name the file and line

    def resume(self, root: str | Path, data: Dataset, examples: Sequence[Example] | None = None
               ) -> tuple[JointModel, OnlineEM]:
        """Continue training from the checkpoint in ``root``."""
        state = self.load_state(root)
        if state is None:
            raise FileNotFoundError(f"no checkpoint in {root}")
        model = JointModel.load(root)
        self.history_ = [PassStats(**s) for s in state["history"]]
        self.new_words_ = state.get("new_words", {})
        for m, st in zip(self._msteps(), state.get("msteps", []) or []):
            m.load_state_dict(st)
        return model, self.fit(model, data, examples, start_pass=int(state["passes_done"]))
