"""The new classifiers refitted at the end of the first passes, on that pass's soft labels.

:class:`RefitSGD` is :class:`~gal_ppl.learning.fresh_mstep.FreshSGD` (the paper's SGD with the
new words' lexeme gradients scaled by ``lexeme_boost`` and the new classifiers' by
``classifier_boost``) plus, at the end of each pass of ``refit_passes`` (1-based), a refit of
every new classifier (the bank's ``NEW*``) to the regularised optimum of that pass's M-step
objective, the known classifiers left to SGD. The evidence is read from the batched program's
backward pass, so the learner keeps its tensor program: the loss is ``-Σ_b log P(G_b | x_b,
O_b)``, and by Fisher's identity its gradient with respect to an object's logit ``a_oc =
β_c·x_o + b_c`` is

    ∂(-log P(G | x, O)) / ∂a_oc = σ(a_oc) − q_oc,        q_oc = E_{P(z, w | x, O, G)}[w_oc]

so the E-step's marginal ``q_oc = σ(a_oc) − ∂loss/∂a_oc`` comes free of the gradient the update
computes anyway (a hook on the logits, ``BatchedProgram.logit_hooks``).
A lesson whose beam never names ``c`` has a zero gradient there (``q = σ(a)``: no evidence) and
is not kept. During a refit pass each new classifier keeps the standardised features ``x_o``
and ``q_oc`` of every object of the lessons that named it (at most ``max_objects``, the oldest
dropped: bounded, so ``gal train`` stays online), and at the pass's end
(:meth:`RefitSGD.end_pass`) its ``(β_c, b_c)`` becomes the MAP of

    Σ_o [q_o log σ(β·x_o + b) + (1 − q_o) log(1 − σ(β·x_o + b))] − ½ (θ − m)ᵀ P (θ − m)

by :func:`~gal_ppl.learning.laplace.fit_laplace` (Newton steps from the current weights), the
prior :func:`~gal_ppl.learning.laplace.channel_prior` of the channel's known classifiers (mean
0 weights with their per-feature spread, their mean bias) with its variances times
``prior_scale``. With ``iterations = n`` the refit is followed by ``n`` rounds of batch EM on
the new classifiers alone: the E-step again on the pass's lessons that named one (the lexicon as
the pass left it, the refitted classifiers; its soft labels through the same hook, no parameter
stepped), then the refit on those soft labels. θ does not move during the rounds, so neither do the
lessons' parses, forms and log-priors: the first round's minibatch program keeps each
minibatch's problem structure (``BatchedProgram.kept_batches``) and the later rounds
recompute only the logits from the refitted classifiers and read the soft labels from the
gradient of ``-Σ log P(G)`` with respect to them (:meth:`RefitSGD._rescore`: the same values
as a rebuilt program's). An object seen in several lessons of the pass (the same scene, its
features equal) is fitted once with weight the times seen and label the mean of its soft
labels, the same objective. The buffer is emptied after each refit; outside
the refit passes nothing is kept and the update is FreshSGD's.

With ``refit_every = k`` a refit pass also refits, with its rounds, after every ``k`` of its
examples (on the pass's lessons so far); with ``tol`` a block of rounds stops once a round
raised the MAP-EM objective by less than ``tol`` nats (at most ``iterations`` rounds).

With ``newton_steps = k`` each refit takes at most ``k`` of those Newton steps from the
current weights (a partial M-step: generalised EM, each step raising the objective; None: to
the optimum).

With ``lexeme_l2 = λ`` each round also refits, from the same E-step, the parser's weights of the
new words' lexemes on the first round's beams (:class:`~gal_ppl.learning.beam_lexemes.BeamLexemes`:
the forms' posterior as the gradient of ``Σ log P(G)`` with respect to the beams' log-priors,
at most ``lexeme_steps`` L-BFGS iterations up ``Σ q log P(z | x; θ_S) − (λ / 2) ‖θ_S‖²``; only
at the passes ``lexeme_passes`` when given); the
lexicon and the new classifiers then move together, and the objective the rounds never lower
is ``Σ log P(G)`` plus both log-priors.
With ``lexicon_prox = λ`` instead, each round refits the whole lexicon the same way: every θ
entry the kept beams use (the supervised words' lexemes and the template items too), the
penalty ``(λ / 2) ‖θ − θ⁰‖²`` toward the weights ``θ⁰`` at the refit's start (a proximal EM
step: a ridge toward 0 would erase the supervised lexicon). An option, off by default
(docs/experiments.md, "refit7").

With ``extrapolate = ω`` the end of a refit pass that follows a refit pass first moves θ_S, the
new words' lexeme weights, ``ω`` times its change over the pass further (:meth:`RefitSGD._over_relax`,
one over-relaxed EM step), then refits. Off by default: on the validation splits it brought pass 2
within 0.01 of the final, on one of them by a lower final, and not on the test split.

With ``carry = True`` a refit pass that follows a refit pass keeps the pass before's lessons (those
that named a new classifier): each refit's rounds E-step them beside this pass's lessons so far,
a lesson of the pass before dropped once this pass has seen its example again (by sentence,
scene and target), so every refit of the pass is batch EM over every example seen so far at the
parameters now (incremental EM over the kept examples, Neal & Hinton 1998), not over this
pass's first ``refit_every`` examples alone; the refit before the first round is then left out
(its evidence would be this pass's lessons alone). Off by default.

``--mstep refit`` (``gal train``, ``gal experiment paper``) is :data:`REFIT_PASSES`,
:data:`REFIT_PRIOR_SCALE`, :data:`REFIT_ITERATIONS`, :data:`REFIT_NEWTON_STEPS`, :data:`REFIT_TOL`
and FreshSGD's factors, chosen on the protocol's validation split (docs/experiments.md, "(40),
curve2" and "refit3"; "refit4" for the mid-pass refits and the convergence test, not chosen).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import pyro
import torch

from gal_ppl.learning.beam_lexemes import BeamLexemes
from gal_ppl.learning.fresh_mstep import FRESH_CLASSIFIER_BOOST, FRESH_LEXEME_BOOST, FreshSGD, is_fresh_classifier
from gal_ppl.learning.laplace import DT, GaussianPrior, channel_prior, fit_laplace, fit_map, scaled_prior
from gal_ppl.params import channel_of_param

__all__ = ["REFIT_EXTRAPOLATE", "REFIT_ITERATIONS", "REFIT_LEXEME_L2", "REFIT_LEXEME_STEPS", "REFIT_NEWTON_STEPS",
           "REFIT_PASSES", "REFIT_PRIOR_SCALE", "REFIT_TOL", "RefitSGD", "soft_labels"]

#: ``--mstep refit``'s passes, prior scale and rounds of batch EM (chosen on the validation split)
REFIT_PASSES = (1, 2)
REFIT_PRIOR_SCALE = 1.0
REFIT_ITERATIONS = 4
#: a block of rounds stops once a round raised the MAP-EM objective by less than this many nats
#: (None: always ``iterations`` rounds; at most 12 rounds with 0.5 lifted pass 2 on validation at
#: +16-29% protocol CPU, docs/experiments.md "refit4")
REFIT_TOL: float | None = None
#: Newton steps of each refit (None: to the optimum, :func:`~gal_ppl.learning.laplace.fit_laplace`)
REFIT_NEWTON_STEPS: int | None = 2
#: the new lexemes' ridge in the rounds (None: θ left to SGD) and their L-BFGS iterations a round
#: (1.0 with two EM restarts after pass 1 held on validation but left the test split's pass 2
#: 0.019 short at +37% protocol CPU: docs/experiments.md, "refit5")
REFIT_LEXEME_L2: float | None = None
REFIT_LEXEME_STEPS = 5
#: at the end of a refit pass that follows a refit pass, before its refit, the new words'
#: lexeme weights θ_S moved this many times their change over the pass further (over-relaxed
#: EM, one step; None: not moved). 1.0 held issue 23's "within 2 passes" on the three
#: validation splits, on one of them by a lower final, and left the test split's pass 2 0.022
#: short (docs/experiments.md, "refit6"): an option, off
REFIT_EXTRAPOLATE: float | None = None


def soft_labels(logits: torch.Tensor, grad: torch.Tensor) -> torch.Tensor:
    """``q = σ(a) − ∂loss/∂a`` (module docstring), clamped to [0, 1] against rounding."""
    return (torch.sigmoid(logits) - grad).clamp(0.0, 1.0)


def _merged(keys: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``(rows, q, weights)`` of evidence with objects' ``keys`` and soft labels ``q``, each
    object seen in several lessons once (``rows``: the place of its first sighting, in key
    order), its weight the times seen and its label their mean: ``Σ_o [q_o log σ + (1 − q_o)
    log(1 − σ)]`` over the repeats is ``n (q̄ log σ + (1 − q̄) log(1 − σ))``, the same objective
    (weights None, the rows in order: nothing to merge)."""
    uniq, first, inv = np.unique(keys, return_index=True, return_inverse=True)
    if len(uniq) == len(keys):
        return np.arange(len(keys)), q, None
    n = np.bincount(inv, minlength=len(uniq)).astype(np.float64)
    total = np.zeros(len(uniq))
    np.add.at(total, inv, q)          # in the order seen, as a running sum
    return first, total / n, n


def _lesson_key(lesson: Any) -> tuple:
    """What makes two lessons of different passes the same example: sentence, scene, target."""
    return lesson.sentence, lesson.scene.id, repr(lesson.target)


def _check_scale(name: str, v: Any) -> None:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
        raise ValueError(f"RefitSGD {name} must be a finite number > 0, got {v!r}")


class RefitSGD(FreshSGD):
    """FreshSGD with the new classifiers refitted at the end of ``refit_passes`` (module docstring)."""

    def __init__(self, learning_rate: float = 0.1, decay: float = 1e-5,
                 lexeme_boost: float = FRESH_LEXEME_BOOST, classifier_boost: float = FRESH_CLASSIFIER_BOOST,
                 refit_passes: Iterable[int] = REFIT_PASSES, prior_scale: float = REFIT_PRIOR_SCALE,
                 max_objects: int = 20000, known_scale: float | None = None,
                 iterations: int = REFIT_ITERATIONS, newton_steps: int | None = REFIT_NEWTON_STEPS,
                 refit_every: int | None = None, tol: float | None = REFIT_TOL,
                 lexeme_l2: float | None = REFIT_LEXEME_L2, lexeme_steps: int = REFIT_LEXEME_STEPS,
                 lexeme_passes: Iterable[int] | None = None, extrapolate: float | None = REFIT_EXTRAPOLATE,
                 lexicon_prox: float | None = None, carry: bool = False):
        super().__init__(learning_rate, decay, lexeme_boost=lexeme_boost, classifier_boost=classifier_boost)
        passes = tuple(sorted(set(refit_passes)))
        if any(isinstance(k, bool) or not isinstance(k, int) or k < 1 for k in passes):
            raise ValueError(f"RefitSGD refit_passes must be passes numbered from 1, got {refit_passes!r}")
        _check_scale("prior_scale", prior_scale)
        if known_scale is not None:
            _check_scale("known_scale", known_scale)
        if isinstance(max_objects, bool) or not isinstance(max_objects, int) or max_objects < 1:
            raise ValueError(f"RefitSGD max_objects must be a positive integer, got {max_objects!r}")
        if isinstance(iterations, bool) or not isinstance(iterations, int) or iterations < 0:
            raise ValueError(f"RefitSGD iterations must be an integer >= 0, got {iterations!r}")
        if newton_steps is not None and (isinstance(newton_steps, bool) or not isinstance(newton_steps, int)
                                         or newton_steps < 1):
            raise ValueError(f"RefitSGD newton_steps must be None or an integer >= 1, got {newton_steps!r}")
        if refit_every is not None and (isinstance(refit_every, bool) or not isinstance(refit_every, int)
                                        or refit_every < 1):
            raise ValueError(f"RefitSGD refit_every must be None or an integer >= 1, got {refit_every!r}")
        if tol is not None:
            _check_scale("tol", tol)
        if lexeme_l2 is not None:
            _check_scale("lexeme_l2", lexeme_l2)
        if lexicon_prox is not None:
            _check_scale("lexicon_prox", lexicon_prox)
            if lexeme_l2 is not None:
                raise ValueError("RefitSGD takes lexeme_l2 (θ_S alone) or lexicon_prox (all of θ), not both")
        if isinstance(lexeme_steps, bool) or not isinstance(lexeme_steps, int) or lexeme_steps < 1:
            raise ValueError(f"RefitSGD lexeme_steps must be an integer >= 1, got {lexeme_steps!r}")
        if extrapolate is not None:
            _check_scale("extrapolate", extrapolate)
        self.extrapolate = None if extrapolate is None else float(extrapolate)
        self._theta_s: torch.Tensor | None = None    # θ_S at the end of the last refit pass, before its refit
        self.lexeme_l2 = None if lexeme_l2 is None else float(lexeme_l2)
        #: the whole lexicon (every θ entry the kept beams use) refitted in the rounds, a proximal
        #: ridge of this strength toward θ at the refit's start (None: not; beam_lexemes' docstring)
        self.lexicon_prox = None if lexicon_prox is None else float(lexicon_prox)
        if not isinstance(carry, bool):
            raise ValueError(f"RefitSGD carry must be a bool, got {carry!r}")
        #: the pass before's lessons kept for this pass's rounds (module docstring)
        self.carry = carry
        self._carried: list[Any] = []
        self.lexeme_steps = lexeme_steps
        self.lexeme_passes = None if lexeme_passes is None else tuple(sorted(set(lexeme_passes)))
        if self.lexeme_passes is not None and not set(self.lexeme_passes) <= set(passes):
            raise ValueError(f"RefitSGD lexeme_passes must be refit passes, got {lexeme_passes!r}")
        self._beams: BeamLexemes | None = None
        self.iterations, self.newton_steps = iterations, newton_steps
        self.refit_every, self.tol = refit_every, None if tol is None else float(tol)
        self._pass_seen = 0
        self._program: Any = None
        self._lessons: dict[int, Any] = {}
        self._priors: dict[str, GaussianPrior] = {}
        #: after each E-step round: Σ log P(G | x, O) over the round's lessons plus the refitted
        #: classifiers' log prior (up to a constant), which batch EM never lowers
        self.objective_: list[float] = []
        self.refit_passes, self.prior_scale, self.max_objects = passes, float(prior_scale), max_objects
        self.known_scale = None if known_scale is None else float(known_scale)
        self.passes_done = 0
        self.refits_ = 0
        self._evidence: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
        self._scene_no: dict[str, int] = {}
        self._numbers = 0
        self._renumbered: dict[tuple[str, str], list[int]] = {}
        self._scene_x: dict[tuple[int, str], tuple[torch.Tensor, torch.Tensor]] = {}
        self._tables: dict[str, tuple[int, torch.Tensor, np.ndarray]] = {}
        self._plans: dict[tuple[str, ...], tuple[Any, list]] = {}
        self._stacked: dict[int, dict] = {}
        self._counts: dict[str, int] = {}

    # ------------------------------------------------------------------ the evidence
    def collecting(self) -> bool:
        """Whether the pass now running is one whose end refits."""
        return self.passes_done + 1 in self.refit_passes

    def observe(self, program: Any) -> None:
        """Read the soft labels of ``program``'s minibatches (a program without logit hooks,
        the per-lesson one, gives none: then nothing is refitted)."""
        hooks = getattr(program, "logit_hooks", None)
        if hooks is not None and self._seen not in hooks:
            hooks.append(self._seen)
            self._program = program

    def _plan(self, program: Any, channels: list[str]) -> list[tuple[str, torch.Tensor, list[str]]]:
        """Per channel of ``channels`` with a classifier to keep evidence for: ``(channel, those
        classifiers' columns of the minibatch's logits, the classifiers)`` (made again when the
        stacked rows change)."""
        rows_of = program.bank_rows.channels()
        key = tuple(channels)
        hit = self._plans.get(key)
        if hit is not None and hit[0] is rows_of:
            return hit[1]
        plan, u0 = [], 0
        for ch in channels:
            names = rows_of[ch]
            mine = [(u0 + i, c) for i, c in enumerate(names) if self.known_scale is not None or is_fresh_classifier(c)]
            if mine:
                plan.append((ch, torch.tensor([u for u, _ in mine]), [c for _, c in mine]))
            u0 += len(names)
        self._plans[key] = (rows_of, plan)
        return plan

    def _seen(self, program: Any, rows: list, channels: list[str], counts: Any, logits: torch.Tensor,
              grad: torch.Tensor) -> None:
        """The backward pass's gradient of a minibatch's ``(B, M, U)`` logits (the columns the
        stacked rows of ``channels``, channel after channel). Kept per classifier: its soft
        labels and the objects' keys (the scene's number, the row); the features are read at
        the refit (:meth:`_features`)."""
        if not self.collecting():
            return
        plan = self._plan(program, channels)
        if not plan:
            return
        m = logits.shape[1]
        objects = np.arange(m)[None, :] < np.asarray(counts)[:, None]      # (B, M)
        for ch, cols, names in plan:
            g = grad[:, :, cols]
            named = (g != 0).any(1).numpy()              # (B, F): the lessons whose beam names the column
            some = np.flatnonzero(named.any(1)).tolist()
            if not some:
                continue
            q = soft_labels(logits[some][:, :, cols], g[some]).to(DT).numpy()
            nos = np.array([self._scene_number(program, rows[j][1], ch, m) for j in some], dtype=np.int64)
            # each object's key: (its scene's number, its row), to merge an object seen in several lessons
            keys = nos[:, None] * (1 << 20) + np.arange(m)[None, :]
            live = objects[some]
            for f, c in enumerate(names):
                keep = live & named[some, f][:, None]
                if keep.any():
                    self._add(c, q[:, :, f][keep], keys[keep])

    def _scene_number(self, program: Any, lesson: Any, channel: str, m: int) -> int:
        """The number of ``lesson``'s scene (numbered as first seen; a scene whose features on
        ``channel`` differ from those that scene's number was given with gets a number of its
        own), its standardised features kept; the lesson kept for the rounds."""
        self._lessons.setdefault(id(lesson), lesson)
        x = lesson.features[channel]
        sid = lesson.scene.id
        no = self._scene_no.get(sid)
        if no is None:
            no = self._scene_no[sid] = self._numbers
            self._numbers += 1
        for k in (no, *self._renumbered.get((sid, channel), ())):
            hit = self._scene_x.get((k, channel))
            if hit is None:
                self._scene_x[(k, channel)] = (x, program.standardised(sid, channel, x, m)[:len(x)])
                return k
            if hit[0] is x or torch.equal(hit[0], x):
                return k
        k = self._numbers
        self._numbers += 1
        self._renumbered.setdefault((sid, channel), []).append(k)
        self._scene_x[(k, channel)] = (x, program.standardised(sid, channel, x, m)[:len(x)])
        return k

    def _add(self, c: str, q: np.ndarray, keys: np.ndarray) -> None:
        """Evidence for ``c``: objects' soft labels ``q`` and keys (scene number · 2^20 + row)."""
        ev = self._evidence.setdefault(c, [])
        ev.append((q, keys))
        self._counts[c] = self._counts.get(c, 0) + len(q)
        while self._counts[c] > self.max_objects and len(ev) > 1:   # the oldest lessons dropped
            self._counts[c] -= len(ev.pop(0)[0])

    def evidence(self, c: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """``(x, q, weights)`` kept for ``c``: the standardised features and soft labels of its
        objects, each object seen in several lessons once (:func:`_merged`; weights None: none
        was)."""
        ev = self._evidence[c]
        keys = np.concatenate([e[1] for e in ev])
        rows, q, n = _merged(keys, np.concatenate([e[0] for e in ev]))
        keys = keys[rows]
        table, start = self._features(self.model.bank.channel_of[c])
        x = table[torch.from_numpy(start[keys >> 20] + (keys & ((1 << 20) - 1)))]
        return x, torch.from_numpy(q), None if n is None else torch.from_numpy(n)

    def _features(self, channel: str) -> tuple[torch.Tensor, np.ndarray]:
        """Every numbered scene's standardised features on ``channel`` stacked (float64), and
        each scene number's first row there (made again when scenes were numbered since)."""
        hit = self._tables.get(channel)
        if hit is not None and hit[0] == len(self._scene_x):
            return hit[1], hit[2]
        start = np.zeros(self._numbers, dtype=np.int64)
        blocks, at = [], 0
        for (no, ch), (_, x) in self._scene_x.items():
            if ch == channel:
                start[no] = at
                blocks.append(x)
                at += len(x)
        table = torch.cat(blocks).to(DT)
        self._tables[channel] = (len(self._scene_x), table, start)
        return table, start

    # ------------------------------------------------------------------ the refit
    def update(self, params: Mapping[str, torch.Tensor], records: Any, t: int, n: int) -> None:
        """FreshSGD's step; with ``refit_every = k``, during a refit pass, also the refit and its
        rounds (:meth:`_refit_rounds`) after every ``k`` examples of the pass, on the pass's
        lessons so far (their soft labels then those of the last round, the later lessons'
        from their updates)."""
        super().update(params, records, t, n)
        if self.refit_every is None or not self.collecting():
            return
        before, self._pass_seen = self._pass_seen, self._pass_seen + n
        if self._pass_seen // self.refit_every > before // self.refit_every and self._evidence:
            self._refit_rounds()

    def _refit_rounds(self) -> None:
        """The refit, then ``iterations`` rounds of E-step and refit on the pass's lessons so
        far (fewer when ``tol`` is set and a round raised the objective by less than ``tol``
        nats; with lessons carried from the pass before, no refit before the first round)."""
        rounds = self.iterations if self._program is not None else 0
        if not (self._carried and rounds):
            self.refit()
        kept: list = []
        self._stacked = {}
        start = len(self.objective_)
        for r in range(rounds):
            self._evidence, self._counts = {}, {}
            if r == 0:
                self._estep(kept)
            else:
                self._rescore(kept)
            self.refit()
            if self._beams is not None and self._beams.ok:   # the new lexemes, from the same E-step
                theta = self._beams.fit(self._lexicon_l2(), self.lexeme_steps)
                w = self.model.parser.weights
                with torch.no_grad():
                    w.index_copy_(0, self._beams.index, theta.to(w.dtype))
            if (self.tol is not None and len(self.objective_) - start >= 2
                    and self.objective_[-1] - self.objective_[-2] < self.tol):
                break
        self._stacked, self._beams = {}, None

    def end_pass(self, k: int) -> None:
        """The end of pass ``k`` (0-based): refit the new classifiers when it is a refit pass
        (θ_S first over-relaxed, :meth:`_over_relax`, when the pass before was one too)."""
        if k + 1 in self.refit_passes:
            self._over_relax(k)
            self._refit_rounds()
        self._carried = self._pass_lessons() if self.carry and k + 2 in self.refit_passes else []
        self.passes_done = k + 1
        self._pass_seen = 0
        self._evidence, self._counts, self._lessons, self._priors, self._scene_no = {}, {}, {}, {}, {}
        self._scene_x, self._tables, self._renumbered, self._numbers, self._stacked = {}, {}, {}, 0, {}

    def _over_relax(self, k: int) -> None:
        """With ``extrapolate = ω``, at the end of refit pass ``k`` (0-based) after refit pass
        ``k - 1``: ``θ_S ← θ_S + ω (θ_S − θ_S')``, ``θ_S'`` the new words' lexeme weights at the
        end of pass ``k - 1`` (before its refit): one over-relaxed EM step (Salakhutdinov &
        Roweis 2003) along the pass's change. Over passes 3-10 SGD moves the new lexemes and the
        new classifiers together, a word from the constant that first took it to the one whose
        classifier learned its objects (docs/experiments.md, "refit6"); the step takes pass 2
        further along that way. θ_S is then kept for the next refit pass."""
        if self.extrapolate is None or self.model is None:
            return
        idx = self.lexeme_index()
        w = self.model.parser.weights
        with torch.no_grad():
            now = w[idx].detach().clone()
            before = self._theta_s
            if k in self.refit_passes and before is not None and before.shape == now.shape:
                w[idx] = now + self.extrapolate * (now - before.to(now.dtype))
            self._theta_s = now

    def restart_extrapolation(self) -> None:
        """θ_S as it is now becomes what the next over-relaxed step (``extrapolate``) measures the
        pass's change from: after a move outside EM changed the lexicon at a pass's end
        (:func:`~gal_ppl.learning.allocation.rebind_words`), the jump is not EM's direction."""
        if self._theta_s is not None and self.model is not None:
            self._theta_s = self.model.parser.weights.detach()[self.lexeme_index()].clone()

    def _estep(self, kept: list, chunk: int = 128) -> None:
        """The E-step again on the pass's lessons that named a refitted classifier, at the
        parameters now (the lexicon as the pass left it, the classifiers refitted): their soft
        labels come through the logits' hook as in an update; no parameter is stepped (the
        gradients it leaves are dropped). Each scored minibatch's problem structure (the
        parses' log-priors, the forms' literals, the targets: what θ fixes) is appended to
        ``kept`` for :meth:`_rescore`."""
        lessons = self._pass_lessons()
        store = pyro.get_param_store()
        leaves = [p for name, p in store.named_parameters() if channel_of_param(name) is not None]
        total = 0.0
        self._program.kept_batches = kept
        lexemes = ((self.lexeme_l2 is not None or self.lexicon_prox is not None)
                   and (self.lexeme_passes is None or self.passes_done + 1 in self.lexeme_passes))
        try:
            for i in range(0, len(lessons), chunk):
                out = self._program(lessons[i:i + chunk])
                if not lexemes and out.ll is not None and bool(out.keep.any()):
                    ll = out.ll[out.keep].sum()
                    (-ll).backward(inputs=leaves)     # the classifiers' side only: θ's is not needed
                    total += float(ll.detach())
        finally:
            self._program.kept_batches = None
            for _, p in store.named_parameters():
                p.grad = None
        if lexemes:    # the beams kept, the E-step read from them (θ's side too)
            w = self.model.parser.weights
            whole = self.lexicon_prox is not None
            index = torch.arange(w.shape[0]) if whole else self.lexeme_index()
            self._beams = BeamLexemes(w, index, kept, prox=whole)
            self._rescore(kept)
            return
        self._objective(total)

    def _pass_lessons(self) -> list[Any]:
        """This pass's lessons so far that named a new classifier, and the carried lessons of the
        pass before whose example this pass has not seen again (``carry``; one carried lesson
        dropped per lesson of this pass with the same sentence, scene and target)."""
        if not self._carried:
            return list(self._lessons.values())
        carried = {id(lesson) for lesson in self._carried}    # a carried lesson E-stepped joins _lessons
        lessons = [lesson for k, lesson in self._lessons.items() if k not in carried]
        seen: dict[tuple, int] = {}
        for lesson in lessons:
            key = _lesson_key(lesson)
            seen[key] = seen.get(key, 0) + 1
        for lesson in self._carried:
            key = _lesson_key(lesson)
            if seen.get(key, 0):
                seen[key] -= 1
            else:
                lessons.append(lesson)
        return lessons

    def _rescore(self, kept: list) -> None:
        """:meth:`_estep` again on the minibatches ``kept`` by the round before (θ and the
        lessons do not change between rounds, so neither do their parses, forms and
        log-priors): only the logits are recomputed from the classifiers now, and the soft
        labels read from the gradient of ``-Σ log P(G)`` with respect to them, as the hook
        reads them (the same values as a rebuilt program's)."""
        total = 0.0
        beams = self._beams if self._beams is not None and self._beams.ok else None
        priors = beams.log_priors() if beams is not None else None
        posteriors = []
        for i, (rows, channels, counts, m, batch, _) in enumerate(kept):
            log_prior = batch.log_prior.detach()
            if priors is not None:    # at the θ_S now
                log_prior = priors[i].to(log_prior.dtype).requires_grad_(True)
            features = self._stacked.setdefault(i, {})     # the rows' features, stacked once for the rounds
            logits = self._program._logits(rows, channels, m, log_prior.dtype, features).detach().requires_grad_(True)
            ll = dataclasses.replace(batch, log_prior=log_prior, logits=logits).log_likelihood()
            keep = torch.isfinite(ll)
            if not bool(keep.any()):
                posteriors.append(torch.zeros_like(log_prior))
                continue
            s = ll[keep].sum()
            if priors is None:
                (grad,) = torch.autograd.grad(-s, logits)
            else:       # q(z_i) = ∂ log P(G) / ∂ log P(z_i | x)
                grad, g_prior = torch.autograd.grad(-s, (logits, log_prior))
                posteriors.append((-g_prior).clamp(0.0, 1.0))
            self._seen(self._program, rows, channels, counts, logits.detach(), grad)
            total += float(s.detach())
        if beams is not None:
            beams.set_posterior(posteriors)
        self._objective(total)

    def _objective(self, total: float) -> None:
        """``total`` (a round's Σ log P(G)) plus the refitted classifiers' log prior, recorded."""
        bank = self.model.bank
        for c, prior in self._priors.items():
            d = torch.cat([bank.weight[c].detach().to(DT).reshape(-1), bank.bias[c].detach().to(DT).reshape(1)])
            d = d - prior.mean
            total -= 0.5 * float(d @ prior.precision @ d)
        if self._beams is not None and self._beams.ok:
            total -= self._beams.penalty(self._lexicon_l2())
        self.objective_.append(total)

    def _lexicon_l2(self) -> float:
        """The rounds' ridge on θ: ``lexicon_prox`` (all of θ), else ``lexeme_l2`` (θ_S)."""
        return self.lexicon_prox if self.lexicon_prox is not None else (self.lexeme_l2 or 1.0)

    def refit(self) -> None:
        """Every new classifier with evidence to the MAP on it (module docstring), in place."""
        if self.model is None:
            raise RuntimeError("RefitSGD.refit before bind(model)")
        bank = self.model.bank
        fresh = [c for c in bank.names if is_fresh_classifier(c)]
        priors: dict[str, Any] = {}
        for c, ev in self._evidence.items():
            if c not in bank.weight:
                continue
            ch = bank.channel_of[c]
            if ch not in priors:
                priors[ch] = channel_prior(bank, ch, exclude=fresh)
            w, b = bank.weight[c], bank.bias[c]
            init = torch.cat([w.detach().to(DT).reshape(-1), b.detach().to(DT).reshape(1)])
            if is_fresh_classifier(c):
                prior = scaled_prior(priors[ch], self.prior_scale)
            else:      # a known classifier: a trust region around where it is
                assert self.known_scale is not None   # else no evidence was kept for it
                prior = GaussianPrior(init.clone(), priors[ch].precision / self.known_scale)
            self._priors[c] = prior
            x, q, n = self.evidence(c)
            if self.newton_steps is None:
                theta = fit_laplace(x, q, prior, weights=n, init=init).mean
            else:
                theta = fit_map(x, q, prior, weights=n, init=init, max_iter=self.newton_steps)
            if not bool(torch.isfinite(theta).all()):
                continue      # a failed fit leaves the classifier as SGD left it
            with torch.no_grad():   # views of the store's rows during a run: the store is written
                w.copy_(theta[:-1].reshape(w.shape).to(w.dtype))
                b.copy_(theta[-1:].reshape(b.shape).to(b.dtype))
            self.refits_ += 1

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        return {**super().state_dict(), "refit_passes": list(self.refit_passes), "prior_scale": self.prior_scale,
                "max_objects": self.max_objects, "known_scale": self.known_scale, "passes_done": self.passes_done,
                "iterations": self.iterations, "newton_steps": self.newton_steps, "refits": self.refits_,
                "refit_every": self.refit_every, "tol": self.tol,
                "lexeme_l2": self.lexeme_l2, "lexeme_steps": self.lexeme_steps,
                "lexeme_passes": None if self.lexeme_passes is None else list(self.lexeme_passes),
                "extrapolate": self.extrapolate, "lexicon_prox": self.lexicon_prox, "carry": self.carry,
                "theta_s": None if self._theta_s is None else self._theta_s.tolist()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        super().load_state_dict(state)
        self.passes_done = int(state.get("passes_done", self.passes_done))
        self.refits_ = int(state.get("refits", self.refits_))
        if state.get("theta_s") is not None:
            self._theta_s = torch.as_tensor(state["theta_s"], dtype=torch.float64)

    def __repr__(self) -> str:
        return (f"RefitSGD(learning_rate={self.sgd.learning_rate}, decay={self.sgd.decay}, "
                f"lexeme_boost={self.lexeme_boost}, classifier_boost={self.classifier_boost}, "
                f"refit_passes={self.refit_passes}, prior_scale={self.prior_scale}, max_objects={self.max_objects}, "
                f"known_scale={self.known_scale}, iterations={self.iterations}, newton_steps={self.newton_steps}, "
                f"refit_every={self.refit_every}, tol={self.tol}, lexeme_l2={self.lexeme_l2}, "
                f"lexeme_steps={self.lexeme_steps}, lexeme_passes={self.lexeme_passes}, "
                f"extrapolate={self.extrapolate}, lexicon_prox={self.lexicon_prox}, carry={self.carry})")
