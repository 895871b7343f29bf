"""The online EM learner of the paper (Section 4.2): learning new words from ``(x, O, G)``.

Per training example the **E-step** is the inference strategy's posterior over ``(z, w)``
given ``G``; the **M-step** one gradient step on the parser weights ``θ`` and the classifier
weights. For an exact strategy the step direction is the autograd gradient of
``log P(G | x, O)``, which by Fisher's identity equals the paper's expected gradients,
eqs. (8) and (9)::

    ∂/∂θ      = E_{P(z | x, O, G)}[φ(x, z)] − E_{P(z | x)}[φ(x, z)]
    ∂/∂θ_c    = Σ_o (E_{P(w | x, O, G)}[w_oc] − P(w_oc = 1 | o)) φ(o)

For a sampling strategy (MC-SAT) the strategy's ``objective`` is the expected complete-data
log-likelihood under its samples: Monte Carlo EM with the same M-step.

New words: before training, ``k`` new classifiers per channel (``NEW0, NEW1, ...``) join the
bank, each with a new logical constant; every word of the training sentences that the
parser does not know (that no supervised sentence contained: :meth:`Parser.vocabulary`)
gets lexemes pairing it with each new constant, with each existing lexeme's constants, and
with nothing; their weights start at 0.

Schedule: the learning rate of update ``t`` (counted from 0 over all passes) is
``α_t = α_0 / (1 + c·t)`` with ``α_0 = 0.1`` and ``c = 1e-5``, the decay used by the UBL/SPF
learners the paper builds on. The order of pass ``k`` is a permutation drawn from
``numpy.random.default_rng([seed, k])``, so a resumed run repeats an uninterrupted one.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch

from gal_ppl.ccg.parser import tokenize  # the parser's own words: "unknown" means unknown to it
from gal_ppl.data.model import CHANNELS, Dataset, Example
from gal_ppl.inference.base import ZeroProbability
from gal_ppl.joint import JointModel, scene_features


@dataclass
class PassStats:
    """What happened in one pass over the training data."""

    index: int
    updates: int = 0
    skipped_inconsistent: int = 0   # no logical form of the beam can produce G: P(G|x,O) = 0
    skipped_empty: int = 0          # empty beam
    mean_log_likelihood: float = float("nan")
    seconds: float = 0.0


def add_new_words(model: JointModel, sentences: Sequence[str], per_channel: dict[str, int],
                  seed: int = 0, init_scale: float = 0.01) -> dict[str, Any]:
    """Add ``NEW0..`` classifiers and constants, and lexemes for every unknown word.

    New classifiers get small seeded random weights: with all of them at exactly zero every
    new classifier would receive the same gradient and they could never come apart.
    Returns what was added.
    """
    parser, bank = model.parser, model.bank
    gen = torch.Generator().manual_seed(int(seed))
    new_constants: list[str] = []
    i = 0
    for channel in CHANNELS:
        for _ in range(int(per_channel.get(channel, 0))):
            while f"NEW{i}" in bank.names:
                i += 1
            name = f"NEW{i}"
            parser.add_constant(name, channel)
            bank.add(name, channel, init_scale=init_scale, generator=gen)
            model.attributes[name] = channel
            new_constants.append(name)
            i += 1
    # "unknown" = new since the supervised start (the paper's "words new since
    # initialisation"): a word the labelled data showed and the parser learned to skip
    # already has its meaning (nothing) and gets no new lexemes
    known = parser.vocabulary()
    existing = sorted({consts for (_, consts) in parser.lexeme_weights() if consts})
    unknown = sorted({t for s in sentences for t in tokenize(s)} - known)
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
    return {"new_constants": new_constants, "unknown_words": unknown, "lexemes_added": added}


class OnlineEM:
    """The paper's online EM learner over any inference strategy.

    Hyperparameters are stored as given (scikit-learn style); ``fit`` learns in place on the
    :class:`JointModel` and records ``history_`` (one :class:`PassStats` a pass) and
    ``new_words_`` (what :func:`add_new_words` added).

    Example::

        learner = OnlineEM(inference="exact", passes=10, seed=0)
        learner.fit(model, train_dataset)
    """

    def __init__(self, inference: Any = "exact", passes: int = 10, learning_rate: float = 0.1,
                 decay: float = 1e-5, beam: int | None = None, seed: int = 0,
                 new_classifiers: dict[str, int] | None = None, init_scale: float = 0.01,
                 add_words: bool = True, progress: bool = True, checkpoint: str | Path | None = None,
                 callback: Callable[[int, JointModel, PassStats], None] | None = None):
        self.inference = inference
        self.passes = passes
        self.learning_rate = learning_rate
        self.decay = decay
        self.beam = beam
        self.seed = seed
        self.new_classifiers = {"color": 3, "shape": 3} if new_classifiers is None else new_classifiers
        self.init_scale = init_scale
        self.add_words = add_words
        self.progress = progress
        self.checkpoint = checkpoint
        self.callback = callback

    def config(self) -> dict[str, Any]:
        return {"inference": self.inference if isinstance(self.inference, str) else type(self.inference).__name__,
                "passes": self.passes, "learning_rate": self.learning_rate, "decay": self.decay,
                "beam": self.beam, "seed": self.seed, "new_classifiers": self.new_classifiers,
                "init_scale": self.init_scale, "schedule": "lr_t = lr / (1 + decay * t)"}

    # ------------------------------------------------------------------ one update
    def _parameters(self, model: JointModel) -> list[torch.Tensor]:
        params = [model.parser.weights] + list(model.bank.parameters())
        for p in params:
            p.requires_grad_(True)
        return params

    def step(self, model: JointModel, strategy: Any, example: Example, scene, features, t: int) -> float | None:
        """One online EM update; returns ``log P(G|x,O)`` or ``None`` when skipped."""
        problem = model.problem(example.sentence, scene, target=example.target,
                                beam=self.beam or model.beam, features=features)
        if problem is None:
            return None
        try:
            objective = strategy.objective(problem)
        except ZeroProbability:
            return float("-inf")  # no form of the beam can produce G: count it, never step
        if not torch.isfinite(objective):
            return float("-inf")
        params = self._parameters(model)
        grads = torch.autograd.grad(objective, params, allow_unused=True)
        lr = self.learning_rate / (1.0 + self.decay * t)
        with torch.no_grad():
            for p, g in zip(params, grads):
                if g is not None and torch.isfinite(g).all():
                    p.add_(g, alpha=lr)  # ascent on the (expected) log-likelihood
        return float(objective.detach())

    # ------------------------------------------------------------------ passes
    def fit(self, model: JointModel, data: Dataset, examples: Sequence[Example] | None = None,
            start_pass: int = 0) -> "OnlineEM":
        from gal_ppl.inference import get_strategy

        strategy = get_strategy(self.inference)
        exs = list(data.examples if examples is None else examples)
        if not exs:
            raise ValueError("no training examples")
        if self.add_words and start_pass == 0:
            self.new_words_ = add_new_words(model, [e.sentence for e in exs], self.new_classifiers,
                                            seed=self.seed, init_scale=self.init_scale)
        else:
            self.new_words_ = getattr(self, "new_words_", {})
        channels = sorted(set(model.bank.channels))
        feats = {sid: scene_features(data.scene(sid), channels) for sid in {e.scene for e in exs}}
        self.history_: list[PassStats] = list(getattr(self, "history_", []))[:start_pass]
        t = sum(s.updates for s in self.history_)
        for k in range(start_pass, self.passes):
            order = np.random.default_rng([int(self.seed), k]).permutation(len(exs))
            stats = PassStats(index=k)
            lls = []
            t0 = time.perf_counter()
            it = order
            if self.progress:
                from tqdm import tqdm
                it = tqdm(order, desc=f"pass {k + 1}/{self.passes}", unit="ex", leave=False)
            for i in it:
                ex = exs[int(i)]
                ll = self.step(model, strategy, ex, data.scene(ex.scene), feats[ex.scene], t)
                if ll is None:
                    stats.skipped_empty += 1
                elif math.isinf(ll):
                    stats.skipped_inconsistent += 1
                else:
                    stats.updates += 1
                    lls.append(ll)
                    t += 1
            stats.seconds = time.perf_counter() - t0
            stats.mean_log_likelihood = float(np.mean(lls)) if lls else float("nan")
            self.history_.append(stats)
            if self.checkpoint is not None:
                self.save_checkpoint(model, self.checkpoint, k + 1)
            if self.callback is not None:
                self.callback(k, model, stats)
        return self

    # ------------------------------------------------------------------ checkpoints
    def save_checkpoint(self, model: JointModel, root: str | Path, passes_done: int) -> None:
        """Write the model and the learner's state (``learner.json``) after a pass, as one
        folder that replaces the previous checkpoint whole (:meth:`JointModel.save`)."""
        model.config.setdefault("training", {}).update(self.config())
        model.save(root, extra={"learner.json": {
            "passes_done": passes_done, "config": self.config(),
            "history": [s.__dict__ for s in self.history_], "new_words": self.new_words_}})

    @staticmethod
    def load_state(root: str | Path) -> dict[str, Any] | None:
        path = Path(root) / "learner.json"
        if not path.exists():
            return None
        return json.loads(path.read_text(encoding="utf-8"))

    def resume(self, root: str | Path, data: Dataset, examples: Sequence[Example] | None = None
               ) -> tuple[JointModel, "OnlineEM"]:
        """Continue training from the checkpoint in ``root``."""
        state = self.load_state(root)
        if state is None:
            raise FileNotFoundError(f"no checkpoint in {root}")
        model = JointModel.load(root)
        self.history_ = [PassStats(**s) for s in state["history"]]
        self.new_words_ = state.get("new_words", {})
        return model, self.fit(model, data, examples, start_pass=int(state["passes_done"]))
