"""The minibatch program of exact online EM: ``B`` lessons as one padded tensor computation.

:class:`BatchedProgram` is the Pyro model of one update under the default learner (the
``exact`` closed form with the Fisher shortcut, :class:`~gal_ppl.learning.guide.EMLoss`): it
reads ``θ`` and the stacked classifier leaves of the channels the minibatch's beams read
with ``pyro.param`` (once each per update: five sites at most on the paper's data), and
scores every lesson whose forms factorise over objects in one
:class:`~gal_ppl.grounding.batch.ProblemBatch`, built from the parses and the parameters
directly, with no per-lesson :class:`~gal_ppl.grounding.GroundingProblem` and no per-lesson
tensor op:

    scores     (D,)       θ·φ(x_b, d) of every derivation of the minibatch: one gather of θ
                          and one index_add over the derivations' feature indices
    log_prior  (B, N)     log P(z_i | x_b) = logsumexp over a form's derivations, padded
                          with -inf, minus the row's logsumexp (Kwiatkowski et al. 2011, eq. 1)
    logits     (B, M, U)  x_o·β_c + b_c: the objects' standardised features (cached per scene,
                          concatenated once per channel) times the channel's stacked leaf
                          ``bank[<channel>].weight`` (every classifier of the channel), the
                          columns every classifier of the channels the minibatch reads (the
                          stacked rows, channel after channel), the rows each lesson's objects
    pos, neg   (B, N, U)  each form's literals in those columns, looked up in a table of the
                          forms seen so far (:class:`FormTable`: a form is compiled once per
                          run, not once per beam it appears in; the beams change with θ, the
                          forms much less)

then ``log P(G_b | x_b, O_b)`` (:meth:`ProblemBatch.log_likelihood`) is one ``pyro.factor``
per lesson inside ``pyro.plate("lessons")`` (one plate object per minibatch size, reused),
an inconsistent lesson (``P(G|x,O) = 0``, ``-inf``) masked out with ``poutine.mask`` (no mask
when every lesson is consistent: the same log-density), while a NaN (or ``+inf``) raises a
:class:`~gal_ppl.errors.GalError` naming the lesson (a NaN feature or parameter is bad input,
not an inconsistent lesson); the loss is the trace's ``-log_prob_sum()`` and
autograd's one backward pass gives every parameter its gradient (no hand-derived gradient).
A lesson reads zeros in the columns its forms do not name (no literal there), so the shared
columns change nothing but the shape. Lessons that do not fit (forms coupling objects,
relation atoms, no cached features) go through :meth:`JointModel.problem` one at a time and
the loss scores them with the strategy's ``objective``, as before.

The values equal the one-lesson-at-a-time computation up to floating-point summation order
(tests/test_learning_pyro.py checks loss and gradient to 1e-9; the frozen ``B = 1``
reference weights to 1e-6 after a pass).

Seam: the minibatch's sentences are parsed in one
:meth:`~gal_ppl.ccg.parser.Parser.parse_many` call, whose
:class:`~gal_ppl.ccg.parse_batch.ParseBatch` holds every beam's derivations as flat feature
arrays (the ones each result's ``log_probs`` uses), so no per-lesson result or tensor is
made; a parser without ``parse_many`` is asked ``parse`` per lesson (its results' arrays read
back), and a parse result that is not a :class:`~gal_ppl.ccg.result.ParseResult` is scored
by its ``log_probs()``, one lesson at a time (the same values).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from itertools import chain
from typing import Any

import numpy as np
import pyro
import torch
import torch.nn.functional as F
from pyro import poutine

from gal_ppl.ccg.parse_batch import ParseBatch
from gal_ppl.ccg.result import ParseResult
from gal_ppl.errors import GalError
from gal_ppl.grounding.batch import ProblemBatch, form_truth_table
from gal_ppl.joint import form_symbols
from gal_ppl.models.program import PARSER_PARAM, JointProgram, Lesson, StackedRows, bank_param_names

__all__ = ["BatchedLessons", "BatchedProgram", "FormTable"]

_NUMPY = {torch.float64: np.float64, torch.float32: np.float32}   # θ's dtype in numpy


def _padded_zeros(n: int, dtype: torch.dtype) -> torch.Tensor:
    """``n`` zeros and a last ``-inf`` (the padding slot), made in numpy where it can (a
    tensor's item assignment costs more than the rest of it)."""
    np_dtype = _NUMPY.get(dtype)
    if np_dtype is None:
        base = torch.zeros(n + 1, dtype=dtype)
        base[n] = -math.inf
        return base
    out = np.zeros(n + 1, dtype=np_dtype)
    out[n] = -math.inf
    return torch.from_numpy(out)


@dataclass
class BatchedLessons:
    """What :class:`BatchedProgram` returns for a minibatch of ``n`` lessons.

    ``index``: the positions (in the minibatch) of the lessons scored together; ``ll`` (len
    ``index``,) their ``log P(G|x,O)`` (``-inf`` where zero), ``keep`` the finite ones;
    ``alone``: ``{position: GroundingProblem or None}`` for the others (None: empty beam)."""

    n: int
    index: list[int] = field(default_factory=list)
    ll: torch.Tensor | None = None
    keep: torch.Tensor | None = None
    alone: dict[int, Any] = field(default_factory=dict)


class FormTable:
    """The logical forms seen by one :class:`BatchedProgram`, each compiled once against the
    bank's classifier **slots** (every materialised classifier, channel after channel in the
    stacked rows' order: slot = the channel's offset + the classifier's row in its leaf).

    :meth:`entry` gives a form's ``(form, id, channel bits, ok)``: ``id`` its row in
    ``signs`` (``(forms, slots)`` int8, ``+1``/``-1`` for a positive/negated literal of a
    conjunction) and ``const`` (no literal: the empty conjunction, or a form that is not a
    conjunction, whose ``(slots, truth table)`` is ``general[id]``); ``ok`` is False for a
    form the batch cannot take (relations, a classifier without a row, no factorisation,
    more atoms than the kernel's tables hold: :func:`~gal_ppl.grounding.batch.form_truth_table`).
    Keyed by the form object (its id, holding the form); equal forms that are distinct objects
    get a row each, with the same values. Laid out anew when the bank's stacked rows change."""

    LIMIT = 1 << 16    # forms held before the table is emptied (between minibatches)

    def __init__(self) -> None:
        self.rows_of: dict[str, list[str]] | None = None
        self.clear()

    def clear(self) -> None:
        self.ids: dict[int, tuple[Any, int, int, bool]] = {}
        self.signs = np.zeros((64, len(getattr(self, "slot_of", ()))), dtype=np.int8)
        self.const = np.zeros(64, dtype=bool)
        self.is_general = np.zeros(64, dtype=bool)
        self.general: dict[int, tuple[tuple[int, ...], torch.Tensor]] = {}
        self.size = 0
        self._columns: dict[int, np.ndarray | None] = {}
        self._chans: dict[int, list[str]] = {}

    def layout(self, rows_of: dict[str, list[str]], channel_of: dict[str, str]) -> None:
        """Use the slots of ``rows_of`` (channel -> the classifiers of its stacked rows)."""
        if rows_of is self.rows_of:
            return
        self.rows_of = rows_of
        self.channels = list(rows_of)
        self.bit = {ch: 1 << k for k, ch in enumerate(self.channels)}
        self.slot_of: dict[str, int] = {}
        self.slot_channel = []
        for k, ch in enumerate(self.channels):
            for c in rows_of[ch]:
                self.slot_of[c] = len(self.slot_of)
                self.slot_channel.append(k)
        self.channel_bit = {c: self.bit[ch] for c, ch in channel_of.items() if ch in self.bit}
        self.clear()

    def entry(self, z: Any) -> tuple[Any, int, int, bool]:
        got = self.ids.get(id(z))
        if got is not None and got[0] is z:
            return got
        return self._add(z)

    def _add(self, z: Any) -> tuple[Any, int, int, bool]:
        classifiers, relations = form_symbols(z)
        names, table, row, cause = form_truth_table(z)
        slot_of = self.slot_of
        ok = (not relations and cause is None and table is not None and set(names) <= classifiers
              and all(c in slot_of for c in classifiers))
        bits = 0
        for c in classifiers:
            bits |= self.channel_bit.get(c, 0)
        k = self.size
        if k == self.signs.shape[0]:
            grow = max(64, k)
            self.signs = np.concatenate([self.signs, np.zeros((grow, self.signs.shape[1]), dtype=np.int8)])
            self.const = np.concatenate([self.const, np.zeros(grow, dtype=bool)])
            self.is_general = np.concatenate([self.is_general, np.zeros(grow, dtype=bool)])
        if ok:
            assert table is not None   # ok says so
            if row is not None:        # a conjunction of literals
                for j, a in enumerate(names):
                    self.signs[k, slot_of[a]] = 1 if (row >> j) & 1 else -1
                self.const[k] = not names
            else:                      # filled in by enumerating its truth table
                self.const[k] = self.is_general[k] = True
                self.general[k] = (tuple(slot_of[a] for a in names), table)
        self.size = k + 1
        out = self.ids[id(z)] = (z, k, bits, ok)
        return out

    def channels_of(self, bits: int) -> list[str]:
        """The channels of ``bits``, in slot order."""
        got = self._chans.get(bits)
        if got is None:
            got = self._chans[bits] = [ch for ch in self.channels if bits & self.bit[ch]]
        return got

    def columns(self, bits: int) -> np.ndarray | None:
        """The slots of the channels in ``bits`` (the minibatch's columns); None: every slot."""
        if bits not in self._columns:
            keep = [self.bit[self.channels[k]] & bits != 0 for k in self.slot_channel]
            self._columns[bits] = None if all(keep) else np.flatnonzero(keep)
        return self._columns[bits]


class BatchedProgram(JointProgram):
    """``model(lessons)`` for the default learner (see the module docstring); a single
    :class:`Lesson` is a minibatch of one.

    ``checks_itself``: the program makes the checks that Pyro's validation would make on its
    one site, itself (a NaN or ``+inf`` ``log P(G|x,O)`` raises :class:`~gal_ppl.errors.GalError`
    before ``pyro.factor``; an inconsistent lesson's ``-inf`` is masked out), and
    :class:`~gal_ppl.learning.optim.OnlineSGD` skips a non-finite gradient and counts it; so
    :class:`~gal_ppl.learning.mstep.EMSVI` steps it with Pyro's validation off (the
    ``Unit`` distribution's argument check, the NaN and infinity warnings on the trace's
    ``log_prob_sum`` and the gradient hooks they register: a fifth of a ``B = 4`` update, and
    no number changes)."""

    checks_itself = True

    def __init__(self, model: Any):
        super().__init__(model)
        self._std: dict[tuple[str, str, int], tuple[Any, Any, torch.Tensor]] = {}   # standardised features
        self._targets: dict[tuple[str, tuple[str, ...]], np.ndarray] = {}
        self.bank_rows = StackedRows(model)       # the classifiers of each channel's stacked rows
        self._forms = FormTable()
        self._plates: dict[int, Any] = {}
        # called as hook(program, rows, channels, counts, logits, grad) with the minibatch logits'
        # gradient in the backward pass (gal_ppl.learning.refit_mstep reads q = σ(a) - grad)
        self.logit_hooks: list[Any] = []
        # a list: each scored minibatch's (rows, channels, counts, M, ProblemBatch, parses) appended,
        # for a caller that recomputes the logits (and the beams' log-priors) alone (refit_mstep's EM rounds)
        self.kept_batches: list | None = None

    # ------------------------------------------------------------------ cached inputs
    def standardised(self, scene_id: str, channel: str, x: torch.Tensor, m: int) -> torch.Tensor:
        """``(x - mean) / std`` of the bank's channel padded with zero rows to ``m`` rows,
        once per scene, channel and ``m`` (the statistics are fixed during EM; a changed
        tensor or statistic is recomputed)."""
        bank = self.model.bank
        mean = bank.mean.get(channel)
        key = (scene_id, channel, m)
        hit = self._std.get(key)
        if hit is not None and hit[0] is x and hit[1] is mean:
            return hit[2]
        out = F.pad(bank.standardise(channel, x), (0, 0, 0, m - x.shape[0]))
        self._std[key] = (x, mean, out)
        return out

    def _target(self, scene: Any, target: Sequence[str]) -> np.ndarray:
        key = (scene.id, tuple(target))
        hit = self._targets.get(key)
        if hit is None:
            ids = set(target)
            object_ids = scene.object_ids
            if not ids.issubset(object_ids):
                raise ValueError(f"target ids not in the scene: {sorted(ids - set(object_ids))}")
            hit = self._targets[key] = np.array([o in ids for o in object_ids], dtype=bool)
        return hit

    def _plate(self, size: int) -> Any:
        """``pyro.plate("lessons", size)``, one object per size (made outside any trace: a
        full-size plate's index site carries nothing)."""
        plate = self._plates.get(size)
        if plate is None:
            with poutine.block():
                plate = self._plates[size] = pyro.plate("lessons", size)
        return plate

    # ------------------------------------------------------------------ the program
    def __call__(self, lessons: Lesson | Sequence[Lesson]) -> BatchedLessons:  # type: ignore[override]  # a batch's program returns the batch, not one problem
        lessons = [lessons] if isinstance(lessons, Lesson) else list(lessons)
        model = self.model
        parser, bank = model.parser, model.bank
        table = self._forms
        table.layout(self.bank_rows.channels(), bank.channel_of)
        if table.size > table.LIMIT:
            table.clear()
        entry, known = table.entry, table.ids.get
        out = BatchedLessons(n=len(lessons))
        rows = []     # (position, lesson, form ids, channel bits)
        parses = _parses(parser, [lesson.sentence for lesson in lessons],
                         [lesson.beam or model.beam for lesson in lessons])
        for i, lesson in enumerate(lessons):
            forms = parses.forms[i]
            if not forms:
                out.alone[i] = None
                continue
            ids, bits, ok = [], 0, True
            for z in forms:
                e = known(id(z))
                if e is None or e[0] is not z:
                    e = entry(z)
                ids.append(e[1])
                bits |= e[2]
                ok = ok and e[3]
            feats = lesson.features
            if (ok and bits and feats is not None and lesson.target is not None
                    and all(ch in feats for ch in table.channels_of(bits))):
                rows.append((i, lesson, ids, bits))
                continue
            problem = model.problem(lesson.sentence, lesson.scene, target=lesson.target,
                                    beam=lesson.beam or model.beam, features=lesson.features, parse=parses.result(i))
            out.alone[i] = problem
            self.parameters_for(problem)
        if out.alone:
            pyro.param(PARSER_PARAM)     # read once; a repeated read is the same site
        if not rows:
            return out
        theta = pyro.param(PARSER_PARAM)
        b = len(rows)
        nf = np.array([len(r[2]) for r in rows], dtype=np.int64)
        mo = np.array([len(r[1].scene.objects) for r in rows], dtype=np.int64)
        n, m = int(nf.max()), int(mo.max())
        bits = 0
        for r in rows:
            bits |= r[3]
        log_prior = self._log_prior(theta, parses, [r[0] for r in rows], n)
        logits = self._logits(rows, table.channels_of(bits), m, log_prior.dtype)
        for hook in self.logit_hooks if logits.requires_grad else ():
            logits.register_hook(functools.partial(hook, self, rows, table.channels_of(bits), mo, logits.detach()))
        form_ids = np.fromiter(chain.from_iterable(r[2] for r in rows), dtype=np.int64, count=int(nf.sum()))
        cols = table.columns(bits)
        form_rows = table.signs[form_ids] if cols is None else table.signs[form_ids][:, cols]
        b_of = np.repeat(np.arange(b), nf)
        i_of = np.arange(len(form_ids)) - np.repeat(np.cumsum(nf) - nf, nf)
        signs = np.zeros((b, n, form_rows.shape[1]), dtype=np.int8)
        signs[b_of, i_of] = form_rows
        const = np.ones((b, n), dtype=bool)
        const[b_of, i_of] = table.const[form_ids]
        general, general_atoms = [], []
        for f in np.flatnonzero(table.is_general[form_ids]).tolist():
            slots, truth = table.general[int(form_ids[f])]
            general.append((int(b_of[f]), int(i_of[f])))
            general_atoms.append((slots if cols is None else tuple(int(np.searchsorted(cols, s)) for s in slots),
                                  truth))
        target = np.zeros((b, m), dtype=bool)
        for j, r in enumerate(rows):
            assert r[1].target is not None  # rows hold only lessons with a target (above)
            target[j, :mo[j]] = self._target(r[1].scene, r[1].target)
        objects = np.arange(m)[None, :] < mo[:, None]
        dtype = log_prior.dtype
        neg = signs == -1
        batch = ProblemBatch([], [], log_prior, logits, torch.from_numpy((signs == 1).astype(np.float64)).to(dtype),
                             torch.from_numpy(neg.astype(np.float64)).to(dtype) if neg.any() else None,
                             torch.from_numpy(const), torch.from_numpy(target), torch.from_numpy(objects),
                             general, general_atoms)
        if self.kept_batches is not None:
            self.kept_batches.append((rows, table.channels_of(bits), mo, m, batch, parses))
        ll = batch.log_likelihood()
        values = ll.detach().numpy()
        bad = np.flatnonzero(np.isnan(values) | (values == math.inf))
        if len(bad):  # not a log-probability: bad input (NaN features, a NaN weight), not an inconsistent lesson
            lesson = rows[int(bad[0])][1]
            raise GalError(f"log P(G|x,O) is {values[bad[0]]} for the lesson {lesson.sentence!r} of scene "
                           f"{getattr(lesson.scene, 'id', '?')!r} ({len(bad)} of the minibatch's {b}): a NaN in "
                           "its features or in the parser's or classifiers' parameters (an inconsistent lesson "
                           "gives -inf)")
        finite = np.isfinite(values)
        keep = torch.from_numpy(finite)
        if finite.all():
            with self._plate(b):
                pyro.factor("log_p_G", ll)
        else:
            with self._plate(b), poutine.mask(mask=keep):  # type: ignore[call-overload]  # a bool tensor; the stub names BoolTensor
                pyro.factor("log_p_G", torch.where(keep, ll, 0.0))
        out.index, out.ll, out.keep = [r[0] for r in rows], ll, keep
        return out

    def _log_prior(self, theta: torch.Tensor, parses: Any, positions: list[int], n: int) -> torch.Tensor:
        """``log P(z_i | x_b)`` (B, N), -inf on padded forms, of the parses at ``positions``
        (see the module docstring)."""
        if not isinstance(parses, ParseBatch):  # results without their arrays: one at a time
            lps = [parses[p].log_probs(theta) for p in positions]
            return torch.stack([F.pad(lp, (0, n - lp.shape[0]), value=-math.inf) for lp in lps])
        # each form's derivations are consecutive, numbered across the minibatch (ParseBatch)
        nf, counts, lens, feats = parses.index(positions)
        off = int(counts.sum())
        starts = np.cumsum(counts) - counts
        rows = np.repeat(np.arange(off), lens)
        cols = torch.from_numpy(feats)
        width = int(counts.max())
        real = np.arange(n)[None, :] < nf[:, None]           # (B, N): the lessons' own forms
        if width == 1:      # one derivation a form: its score is its log-sum
            lse = torch.zeros(off, dtype=theta.dtype).index_add(0, torch.from_numpy(rows), theta[cols])
        else:               # the forms' derivations padded to one width with an -inf slot
            scores = _padded_zeros(off, theta.dtype).index_add(0, torch.from_numpy(rows), theta[cols])
            span = np.arange(width)
            idx = np.where(span[None, :] < counts[:, None], starts[:, None] + span[None, :], off)
            lse = scores[torch.from_numpy(idx)].logsumexp(1)
        # (B, N), -inf on padded forms: the forms are numbered lesson by lesson, as the mask's
        # True entries are in row-major order
        lp = torch.full((len(nf), n), -math.inf, dtype=theta.dtype).masked_scatter(torch.from_numpy(real), lse)
        return lp - lp.logsumexp(1, keepdim=True)

    def _logits(self, rows: list, channels: list[str], m: int, dtype, features: dict | None = None) -> torch.Tensor:
        """``(B, M, U)`` logits: per channel, the minibatch's objects' standardised features,
        each lesson's padded with zero rows to ``M``, times the channel's stacked
        ``pyro.param`` weights (every classifier of the channel: one ``addmm``); a padded
        object's logits are the biases (masked out by ``objects``). ``features``: a dict that
        keeps each channel's stacked features for the next call on the same rows."""
        rows_of = self.bank_rows.channels()
        blocks = []
        for ch in channels:
            x = None if features is None else features.get(ch)
            if x is None:
                xs = [self.standardised(r[1].scene.id, ch, r[1].features[ch], m) for r in rows]
                x = xs[0] if len(xs) == 1 else torch.cat(xs)
                if features is not None:
                    features[ch] = x
            wname, bname = bank_param_names(ch)
            w, bias = pyro.param(wname), pyro.param(bname)
            if w.shape[0] != len(rows_of[ch]):
                raise RuntimeError(f"{wname} has {w.shape[0]} rows but the bank {len(rows_of[ch])} classifiers "
                                   "on the channel: register_parameters(model) after the bank grows")
            blocks.append(torch.addmm(bias, x, w.t()))
        big = blocks[0] if len(blocks) == 1 else torch.cat(blocks, dim=1)
        return big.to(dtype).view(len(rows), m, big.shape[1])

    def __repr__(self) -> str:
        return "BatchedProgram()"


class _Parses:
    """The parses of a parser without :meth:`~gal_ppl.ccg.parser.Parser.parse_many` whose
    results are not :class:`~gal_ppl.ccg.result.ParseResult` objects, by position, as
    :class:`~gal_ppl.ccg.parse_batch.ParseBatch` gives them (each scored by its ``log_probs``)."""

    def __init__(self, results: list):
        self.results, self.forms = results, [r.logical_forms for r in results]

    def result(self, i: int) -> Any:
        return self.results[i]

    def __getitem__(self, i: int) -> Any:
        return self.results[i]


def _parses(parser: Any, sentences: list[str], beams: list[int]) -> Any:
    """The minibatch's parses: one :meth:`~gal_ppl.ccg.parser.Parser.parse_many` call when the
    parser has it, else ``parse`` sentence by sentence."""
    many = getattr(parser, "parse_many", None)
    if many is not None:
        return many(sentences, beam=beams)
    results = [parser.parse(s, beam=b) for s, b in zip(sentences, beams)]
    if all(isinstance(r, ParseResult) for r in results):  # (whose derivations are numbered form by form)
        return ParseBatch.from_results(results)
    return _Parses(results)
