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
    logits     (B, M, K)  x_o·β_c + b_c: the objects' standardised features (cached per scene,
                          concatenated once per channel) times the channel's stacked leaf
                          ``bank[<channel>].weight`` (every classifier of the channel), gathered
                          into each lesson's own columns

then ``log P(G_b | x_b, O_b)`` (:meth:`ProblemBatch.log_likelihood`) is one ``pyro.factor``
per lesson inside ``pyro.plate("lessons")``, an inconsistent lesson (``P(G|x,O) = 0``)
masked out with ``poutine.mask``; the loss is the trace's ``-log_prob_sum()`` and autograd's
one backward pass gives every parameter its gradient (no hand-derived gradient). Lessons
that do not fit (forms coupling objects, relation atoms, no cached features) go through
:meth:`JointModel.problem` one at a time and the loss scores them with the strategy's
``objective``, as before.

The values equal the one-lesson-at-a-time computation up to floating-point summation order
(tests/test_learning_pyro.py checks loss and gradient to 1e-9; the frozen ``B = 1``
reference weights to 1e-6 after a pass).

Seam: the derivations' feature indices come from :meth:`ParseResult.derivation_index`
(what its own ``log_probs`` uses); a parse result without that method is scored by its
``log_probs()`` instead, one lesson at a time (the same values).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pyro
import torch
import torch.nn.functional as F
from pyro import poutine

from gal_ppl.grounding.batch import ProblemBatch, compile_forms, sign_arrays
from gal_ppl.grounding.kernel import UnsupportedForm
from gal_ppl.joint import _beam_symbols
from gal_ppl.models.program import PARSER_PARAM, JointProgram, Lesson, StackedRows, bank_param_names

__all__ = ["BatchedLessons", "BatchedProgram"]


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


class BatchedProgram(JointProgram):
    """``model(lessons)`` for the default learner (see the module docstring); a single
    :class:`Lesson` is a minibatch of one."""

    def __init__(self, model: Any):
        super().__init__(model)
        self._std: dict[tuple[str, str], tuple[Any, Any, torch.Tensor]] = {}   # standardised features
        self._targets: dict[tuple[str, tuple[str, ...]], np.ndarray] = {}
        self._rows = StackedRows(model)       # the classifiers of each channel's stacked rows

    # ------------------------------------------------------------------ cached inputs
    def _standardised(self, scene_id: str, channel: str, x: torch.Tensor) -> torch.Tensor:
        """``(x - mean) / std`` of the bank's channel, once per scene and channel (the
        statistics are fixed during EM; a changed tensor or statistic is recomputed)."""
        bank = self.model.bank
        mean = bank.mean.get(channel)
        hit = self._std.get((scene_id, channel))
        if hit is not None and hit[0] is x and hit[1] is mean:
            return hit[2]
        out = x.to(bank.dtype)
        if mean is not None:
            out = (out - mean) / bank.std[channel]
        self._std[(scene_id, channel)] = (x, mean, out)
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

    # ------------------------------------------------------------------ the program
    def __call__(self, lessons: Lesson | Sequence[Lesson]) -> BatchedLessons:  # type: ignore[override]  # a batch's program returns the batch, not one problem
        lessons = [lessons] if isinstance(lessons, Lesson) else list(lessons)
        model = self.model
        parser, bank = model.parser, model.bank
        out = BatchedLessons(n=len(lessons))
        rows = []     # (position, lesson, parse, forms, classifiers, beam)
        for i, lesson in enumerate(lessons):
            result = parser.parse(lesson.sentence, beam=lesson.beam or model.beam)
            forms = tuple(result.logical_forms)
            if not forms:
                out.alone[i] = None
                continue
            used, rels = _beam_symbols(forms)
            beam = None
            if (not rels and used and lesson.features is not None and lesson.target is not None
                    and all(c in bank.channel_of for c in used)
                    and all(bank.channel_of[c] in lesson.features for c in used)):
                try:
                    beam = compile_forms(forms, used)
                except UnsupportedForm:
                    beam = None
            if beam is None:
                problem = model.problem(lesson.sentence, lesson.scene, target=lesson.target,
                                        beam=lesson.beam or model.beam, features=lesson.features,
                                        parse=result)
                out.alone[i] = problem
                self.parameters_for(problem)
                continue
            rows.append((i, lesson, result, forms, used, beam))
        if out.alone:
            pyro.param(PARSER_PARAM)     # read once; a repeated read is the same site
        if not rows:
            return out
        theta = pyro.param(PARSER_PARAM)
        union: dict[str, int] = {}
        for r in rows:
            for c in r[4]:
                union.setdefault(c, len(union))
        b, n = len(rows), max(len(r[3]) for r in rows)
        m = max(len(r[1].scene.objects) for r in rows)
        k = max(len(r[4]) for r in rows)
        log_prior = self._log_prior(theta, [r[2] for r in rows], n)
        logits = self._logits(rows, union, m, k, log_prior.dtype)
        signs = np.zeros((b, n, k), dtype=np.int8)
        const = np.ones((b, n), dtype=bool)
        target = np.zeros((b, m), dtype=bool)
        objects = np.zeros((b, m), dtype=bool)
        general = []
        for j, (_, lesson, _, forms, used, beam) in enumerate(rows):
            sign_rows, const_rows = sign_arrays(beam)
            signs[j, :sign_rows.shape[0], :sign_rows.shape[1]] = sign_rows
            const[j, :const_rows.shape[0]] = const_rows
            general += [(j, g) for g in beam.general]
            mo = len(lesson.scene.objects)
            assert lesson.target is not None  # rows hold only lessons with a target (above)
            target[j, :mo] = self._target(lesson.scene, lesson.target)
            objects[j, :mo] = True
        dtype = log_prior.dtype
        neg = signs == -1
        batch = ProblemBatch([], [r[5] for r in rows], log_prior, logits,
                             torch.from_numpy((signs == 1).astype(np.float64)).to(dtype),
                             torch.from_numpy(neg.astype(np.float64)).to(dtype) if neg.any() else None,
                             torch.from_numpy(const), torch.from_numpy(target), torch.from_numpy(objects),
                             general)
        ll = batch.log_likelihood()
        keep = torch.isfinite(ll.detach())
        with pyro.plate("lessons", b), poutine.mask(mask=keep):  # type: ignore[call-overload]  # a bool tensor; the stub names BoolTensor
            pyro.factor("log_p_G", torch.where(keep, ll, torch.zeros_like(ll)))
        out.index, out.ll, out.keep = [r[0] for r in rows], ll, keep
        return out

    def _log_prior(self, theta: torch.Tensor, results: list, n: int) -> torch.Tensor:
        """``log P(z_i | x_b)`` (B, N), -inf on padded forms (see the module docstring)."""
        if not all(hasattr(r, "derivation_index") for r in results):
            lps = [r.log_probs(theta) for r in results]
            return torch.stack([F.pad(lp, (0, n - lp.shape[0]), value=-math.inf) for lp in lps])
        d_rows, d_cols, groups = [], [], []
        off = 0
        for r in results:
            ix = r.derivation_index()
            d_rows.append(ix.rows.numpy() + off)
            d_cols.append(ix.cols.numpy())
            groups.append([[d + off for d in g] for g in ix.groups])
            off += ix.n
        f = sum(len(g) for g in groups)
        width = max(len(d) for g in groups for d in g)
        scores = torch.zeros(off, dtype=theta.dtype).index_add(
            0, torch.from_numpy(np.concatenate(d_rows)), theta[torch.from_numpy(np.concatenate(d_cols))])
        # each form's derivations, padded to one width with the appended -inf slot
        form_of = np.full((len(results), n), f, dtype=np.int64)
        if width == 1:
            flat = np.fromiter((g[0] for gs in groups for g in gs), dtype=np.int64, count=f)
            lse = scores[torch.from_numpy(flat)]
        else:
            idx = np.full((f, width), off, dtype=np.int64)
            row = 0
            for gs in groups:
                for g in gs:
                    idx[row, :len(g)] = g
                    row += 1
            padded = torch.cat([scores, scores.new_full((1,), -math.inf)])
            lse = padded[torch.from_numpy(idx)].logsumexp(1)
        row = 0
        for j, gs in enumerate(groups):
            form_of[j, :len(gs)] = np.arange(row, row + len(gs))
            row += len(gs)
        lp = torch.cat([lse, lse.new_full((1,), -math.inf)])[torch.from_numpy(form_of)]
        return lp - lp.logsumexp(1, keepdim=True)

    def _logits(self, rows: list, union: dict[str, int], m: int, k: int, dtype) -> torch.Tensor:
        """``(B, M, K)`` logits: per channel, the minibatch's objects' standardised features
        times the channel's stacked ``pyro.param`` weights (every classifier of the channel:
        one ``addmm``), gathered into each lesson's columns (padding reads an appended zero
        row and column)."""
        bank = self.model.bank
        rows_of = self._rows.channels()
        channels = list(dict.fromkeys(bank.channel_of[c] for c in union))
        blocks, col_of = [], {}
        off = 0
        for ch in channels:
            xs = [self._standardised(r[1].scene.id, ch, r[1].features[ch]) for r in rows]
            x = xs[0] if len(xs) == 1 else torch.cat(xs)
            wname, bname = bank_param_names(ch)
            w, bias = pyro.param(wname), pyro.param(bname)
            blocks.append(torch.addmm(bias, x, w.t()))
            names = rows_of[ch]
            if w.shape[0] != len(names):
                raise RuntimeError(f"{wname} has {w.shape[0]} rows but the bank {len(names)} classifiers "
                                   "on the channel: register_parameters(model) after the bank grows")
            for j, c in enumerate(names):
                col_of[c] = off + j
            off += w.shape[0]
        big = blocks[0] if len(blocks) == 1 else torch.cat(blocks, dim=1)
        total = big.shape[0]
        ridx = np.full((len(rows), m), total, dtype=np.int64)
        cidx = np.full((len(rows), k), off, dtype=np.int64)
        start = 0
        for j, r in enumerate(rows):
            mo = len(r[1].scene.objects)
            ridx[j, :mo] = np.arange(start, start + mo)
            cidx[j, :len(r[4])] = [col_of[c] for c in r[4]]
            start += mo
        padded = F.pad(big.to(dtype), (0, 1, 0, 1))
        return padded[torch.from_numpy(ridx)[:, :, None], torch.from_numpy(cidx)[:, None, :]]

    def __repr__(self) -> str:
        return "BatchedProgram()"
