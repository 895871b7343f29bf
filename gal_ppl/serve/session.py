"""The state of one teaching session: a model, the scenes it can see, the lessons so far.

Every operation that reads or changes the model takes the session's one lock, so lessons are
serialised and a look never sees a half-stepped model. Undo restores the snapshot taken
before the last lesson; reset the model the server started with.

What each operation computes (all under the paper's eq. 1,
``P(G|x,O) = Σ_z Σ_w P(z|x) P(w|O) P(G|z,w)``):

- :meth:`TeachingSession.look`: the beam ``P(z|x)``, the best derivation, the selection
  ``argmax_G P(G|x,O)`` with ``P(o ∈ G)`` per object, and every classifier's ``P(w[o,c]=1|o)``;
- :meth:`TeachingSession.teach`: a lesson (:func:`gal_ppl.serve.lessons.teach`) and what it
  changed: the sentence's lexeme weights (the paper's Figure 5) and the selection before/after;
- :meth:`TeachingSession.ask`: the question of largest expected information gain over the
  shown scene and, with ``pool``, seeded other scenes of the session (it may propose a scene;
  with the M-steps the answer's entropy at the refitted classifiers,
  :func:`gal_ppl.serve.asking_pool.best_question_by_answer_entropy`; without them
  :mod:`gal_ppl.serve.asking`); :meth:`answer` turns its answer into a one-object lesson;
- :meth:`TeachingSession.compare`: strategies side by side
  (:func:`gal_ppl.experiments.compare.compare_strategies`).
"""

from __future__ import annotations

import gc
import random
import re
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

# numpy's unique (the selection's search, inference/predict.py) imports numpy.ma on first use:
# loaded here, with the server, the first lesson does not pay it (12-20 ms of CPU, a tenth of a
# lesson; benchmarks/lesson_speed.py --server, docs/experiments.md)
import numpy.ma  # noqa: F401
import torch

from gal_ppl.ccg.display import draw_derivation
from gal_ppl.ccg.parser import tokenize
from gal_ppl.errors import GalError
from gal_ppl.experiments.compare import compare_strategies, error_vs_samples
from gal_ppl.inference import get_strategy, parse_strategy_spec
from gal_ppl.joint import scene_features
from gal_ppl.learning.logit_uncertainty import reading_logits
from gal_ppl.learning.teaching import start_new_classifiers
from gal_ppl.serve.asking import best_question_among, entropy_bits
from gal_ppl.serve.asking_pool import best_question_by_answer_entropy, best_question_in_pool
from gal_ppl.serve.lessons import introduce_words, snapshot, teach, unknown_words

__all__ = ["ASK_SCORES", "MAX_ASK_POOL", "MODEL_NAME", "NotFound", "RequestError", "TeachingSession"]

#: names a saved model folder may have (no separators, no dots: never a path)
MODEL_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_-]{0,63}")   # use with fullmatch
MAX_SENTENCE = 300
#: the most other scenes an "ask me" question may be about (each costs a parse and a pass of the classifiers)
MAX_ASK_POOL = 16
#: how "ask me" may score a question (TeachingSession.ask)
ASK_SCORES = ("entropy", "epig")


class RequestError(GalError):
    """A request the session cannot answer (the message says why, for the page)."""


class NotFound(RequestError):
    """No such scene or object."""


def freeze_loaded() -> None:
    """Collect the garbage, then move every object alive (the loaded model, its start copy, the
    data and the caches) to the collector's permanent generation (``gc.freeze()``): a
    lesson's full collection then walks only what lessons made, not the whole model. Without
    it a lesson that happens to trigger a generation-2 collection pauses about 0.1 s of CPU,
    the largest lessons of ``benchmarks/lesson_speed.py --server`` (docs/experiments.md). The
    collector never frees a frozen object that ends in a reference cycle, so what may leak is
    bounded by what was alive when it was called (a replaced start model). A process-wide
    setting, so the library leaves it to the program: ``gal serve`` calls it once, after
    building its session; a program that serves one session may do the same."""
    gc.collect()
    gc.freeze()


class TeachingSession:
    """A model and the scenes it is taught on (scikit-learn style: settings as given).

    ``model``: a :class:`gal_ppl.joint.JointModel`; ``scenes``: featurised scenes by id (with
    ``info["_rgb"]`` and object masks for pictures); ``models_dir``: where :meth:`save`
    writes; ``inference``: the strategy spec for looks and lessons; ``lesson_passes`` and
    ``learning_rate``: the online EM updates a lesson takes; ``presuppose``: a look selects
    the best non-empty set (:meth:`gal_ppl.joint.JointModel.select`); ``mstep``: refit the classifiers
    to the kept lessons' evidence (:mod:`gal_ppl.learning.fewshot`) instead of stepping them.
    """

    def __init__(self, model: Any, scenes: dict[str, Any], models_dir: str | Path, *,
                 inference: str = "exact", lesson_passes: int = 20, learning_rate: float = 0.1,
                 seed: int = 0, source: str = "", mstep: bool = True, presuppose: bool = False):

        self.model = model
        self.scenes = dict(scenes)
        self.models_dir = Path(models_dir)
        self.inference = inference
        self.presuppose = bool(presuppose)
        self.lesson_passes = lesson_passes
        self.learning_rate = learning_rate
        self.seed = seed
        self.source = source
        self.mstep = mstep
        self.lock = threading.RLock()
        self._initial = snapshot(model)
        self._history: list[tuple[Any, dict[str, Any]]] = []

    @property
    def taught_words(self) -> set[str]:
        """The words the lessons still in the history introduced (undo and reset take theirs away)."""
        with self.lock:
            return {w for _, lesson in self._history for w in lesson.get("new_words", [])}

    # ------------------------------------------------------------------ scenes
    def scene(self, scene_id: str) -> Any:
        if not isinstance(scene_id, str) or scene_id not in self.scenes:
            raise NotFound(f"no scene {scene_id!r}")
        return self.scenes[scene_id]

    def add_scene(self, scene: Any) -> str:
        with self.lock:
            self.scenes[scene.id] = scene
        return scene.id

    def scene_list(self) -> list[dict[str, Any]]:
        return [{"id": sid, "objects": len(s.objects), "uploaded": bool(s.info.get("uploaded"))}
                for sid, s in self.scenes.items()]

    def _objects(self, scene: Any, ids: Sequence[str] | None, what: str = "objects") -> list[str]:
        if ids is None:
            return []
        if not isinstance(ids, (list, tuple)) or not all(isinstance(o, str) for o in ids):
            raise RequestError(f"'{what}' should be a list of object ids")
        known = set(scene.object_ids)
        bad = [o for o in ids if o not in known]
        if bad:
            raise NotFound(f"scene {scene.id!r} has no object(s) {bad}")
        return [o for o in scene.object_ids if o in set(ids)]

    @staticmethod
    def _sentence(sentence: Any) -> str:
        if not isinstance(sentence, str) or not sentence.strip():
            raise RequestError("type a sentence first")
        if len(sentence) > MAX_SENTENCE:
            raise RequestError(f"the sentence is longer than {MAX_SENTENCE} characters")
        return sentence.strip()

    # ------------------------------------------------------------------ looking
    def _features(self, scene: Any):
        return scene_features(scene, sorted(set(self.model.bank.channels)))

    def classifier_probs(self, scene: Any) -> dict[str, dict[str, float]]:
        """``{object: {classifier: P(w[o,c] = 1 | o)}}`` for every classifier of the bank."""

        names = list(self.model.bank.names)
        with torch.no_grad():
            p = self.model.bank.probs(self._features(scene), names)
        return {oid: {c: float(p[j, k]) for k, c in enumerate(names)} for j, oid in enumerate(scene.object_ids)}

    def look(self, sentence: Any, scene_id: Any) -> dict[str, Any]:
        """The beam, the best derivation, the selection and the classifier probabilities."""

        sentence = self._sentence(sentence)
        with self.lock:
            scene = self.scene(scene_id)
            parse = self.model.parser.parse(sentence, beam=self.model.beam)
            out: dict[str, Any] = {"sentence": sentence, "scene": scene.id, "inference": self.inference,
                                   "classifiers": self.classifier_probs(scene)}
            choice = self.model.select(sentence, scene, get_strategy(self.inference), parse=parse,
                                       presuppose=self.presuppose)
            if choice is None:
                out.update(beam=[], selected=[], prob=None, derivation="", objects=[],
                           note=f"no reading of the sentence: {parse.reason or 'nothing could be parsed'}")
                return out
            out["beam"] = choice.beam()
            try:
                out["derivation"] = draw_derivation(parse.derivation(0))
            except Exception as exc:  # a display problem must not hide the answer
                out["derivation"] = f"(no derivation to show: {exc})"
            marg = choice.object_marginals()
            out["selected"] = list(choice.selected)
            out["prob"] = float(choice.prob)
            out["method"] = choice.method
            out["objects"] = [{"id": oid, "selected": oid in set(choice.selected),
                               "p_in_G": None if marg is None else marg[oid]}
                              for oid in choice.problem.object_ids]
            out["skipped"] = list(choice.problem.info.get("skipped", []))
            return out

    def lexemes(self, sentence: str) -> dict[str, list[dict[str, Any]]]:
        """The lexeme weights of the sentence's words (Figure 5): ``{word: [{constants, weight}]}``,
        largest first; words without lexemes are left out."""

        words = set(tokenize(sentence))
        out: dict[str, list[dict[str, Any]]] = {}
        for (ws, consts), w in self.model.parser.lexeme_weights().items():
            if len(ws) == 1 and ws[0] in words:
                out.setdefault(ws[0], []).append({"constants": list(consts), "weight": float(w)})
        for v in out.values():
            v.sort(key=lambda d: -d["weight"])
        return out

    # ------------------------------------------------------------------ teaching
    def teach(self, sentence: Any, scene_id: Any, objects: Any, known: Any = None) -> dict[str, Any]:
        """One lesson: ``sentence`` describes exactly ``objects`` of the scene (of ``known``
        only, when given). Returns the selection and lexemes before and after."""

        sentence = self._sentence(sentence)
        with self.lock:
            scene = self.scene(scene_id)
            target = self._objects(scene, objects)
            known_ids = None if known is None else self._objects(scene, known, "known")
            if known_ids is not None and not known_ids:
                raise RequestError("a lesson needs at least one object whose answer is known")
            before = self.look(sentence, scene.id)
            lex_before = self.lexemes(sentence)
            snap = snapshot(self.model)
            try:
                info = teach(self.model, scene, sentence, target, known=known_ids,
                             passes=self.lesson_passes, learning_rate=self.learning_rate,
                             inference=self.inference, seed=self.seed + len(self._history),
                             mstep=self.mstep)
            except BaseException:
                self.model = snap  # never leave a half-taught model behind
                raise
            lesson = {"sentence": sentence, "scene": scene.id, "objects": target, "known": known_ids,
                      "new_words": info.get("unknown_words", []), "new_classifiers": info.get("new_constants", []),
                      "updates": info.get("updates"), "skipped": info.get("skipped")}
            self._history.append((snap, lesson))
            after = self.look(sentence, scene.id)
            return {"lesson": lesson, "lessons": len(self._history), "taught_words": sorted(self.taught_words),
                    "before": before, "after": after,
                    "lexemes_before": lex_before, "lexemes_after": self.lexemes(sentence),
                    "log_likelihoods": info.get("log_likelihoods", []), "readings": info.get("readings", [])}

    def lessons(self) -> list[dict[str, Any]]:
        with self.lock:
            return [lesson for _, lesson in self._history]

    def undo(self) -> dict[str, Any]:
        with self.lock:
            if not self._history:
                raise RequestError("nothing to undo: no lesson yet")
            snap, lesson = self._history.pop()
            self.model = snap
            return {"undone": lesson, "lessons": len(self._history), "taught_words": sorted(self.taught_words)}

    def reset(self) -> dict[str, Any]:
        with self.lock:
            self.model = snapshot(self._initial)
            self._history.clear()
            return {"lessons": 0, "taught_words": []}

    def save(self, name: Any) -> dict[str, Any]:
        """Write the taught model as a model folder ``models_dir/name`` (a bare name only)."""
        if not isinstance(name, str) or not MODEL_NAME.fullmatch(name):
            raise RequestError("a model name is 1-64 letters, digits, '-' or '_' (no paths)")
        with self.lock:
            root = (self.models_dir / name).resolve()
            if root.parent != self.models_dir.resolve():  # belt and braces: the regex already forbids it
                raise RequestError("a model name may not leave the models folder")
            self.model.config.setdefault("serve", {})["lessons"] = self.lessons()
            self.model.save(root)
            return {"name": name, "path": str(root), "lessons": len(self._history)}

    # ------------------------------------------------------------------ asking
    def _problem(self, sentence: str, scene: Any, target=None, model: Any = None):
        model = self.model if model is None else model
        problem = model.problem(sentence, scene, target=target)
        if problem is None:
            why = model.parser.parse(sentence, beam=model.beam).reason or "nothing could be parsed"
            raise RequestError(f"no reading of the sentence: {why}")
        return problem.detach()

    def _ask_pool(self, scene: Any, pool: int) -> list[str]:
        """``scene`` and ``pool`` other scenes of the session, drawn without replacement with the
        session's seed and the lessons so far (the same request asks about the same scenes)."""
        if not isinstance(pool, int) or isinstance(pool, bool) or not 0 <= pool <= MAX_ASK_POOL:
            raise RequestError(f"'pool' should be a whole number of other scenes, 0 to {MAX_ASK_POOL}")
        others = [sid for sid in self.scenes if sid != scene.id]
        rng = random.Random(self.seed + len(self._history))
        return [scene.id] + sorted(rng.sample(others, min(pool, len(others))))

    def _answered(self, sentence: str) -> set[tuple[str, str]]:
        """The ``(scene, object)`` pairs whose answer for ``sentence`` the lessons still in the
        history gave: every object of a lesson's scene, the asked object of an answer."""
        out: set[tuple[str, str]] = set()
        for _, lesson in self._history:
            if lesson["sentence"] == sentence and lesson["scene"] in self.scenes:
                ids = lesson["known"] if lesson["known"] is not None else self.scenes[lesson["scene"]].object_ids
                out |= {(lesson["scene"], o) for o in ids}
        return out

    def ask(self, sentence: Any, scene_id: Any, pool: int = 0, score: str = "entropy") -> dict[str, Any]:
        """The (scene, object) whose answer is expected to tell most about what ``sentence``
        means, over the scene and ``pool`` other scenes of the session (:meth:`_ask_pool`;
        ``"scene"`` of the answer is the one to show, ``"proposed_scene"`` whether it is not
        ``scene_id``). Objects whose answer the lessons of the sentence already gave are not
        asked about. ``score``: ``"entropy"`` (the page's, the answer's entropy at the refitted
        classifiers) or ``"epig"`` (:func:`~gal_ppl.serve.asking_pool.best_question_in_pool`,
        measured no better than random questions: docs/serve.md); without the M-steps, or
        for readings that are not conjunctions, the exact gain of :mod:`gal_ppl.serve.asking`."""

        sentence = self._sentence(sentence)
        if score not in ASK_SCORES:
            raise RequestError(f"'score' should be one of {', '.join(ASK_SCORES)}")
        with self.lock:
            scene = self.scene(scene_id)
            sids = self._ask_pool(scene, pool)
            scenes = {sid: self.scenes[sid] for sid in sids}
            exclude = self._answered(sentence)
            if all((sid, o) in exclude for sid in sids for o in scenes[sid].object_ids):
                raise RequestError("every object of these scenes has its answer from a lesson already: "
                                   "ask about other scenes, or teach another scene")
            model = self.model
            if unknown_words(model, sentence):
                # the hypotheses about a new word are the lexemes its first lesson would add:
                # add them, with the same seed, to a copy
                model = snapshot(model)
                introduce_words(model, sentence, seed=self.seed + len(self._history))
                if self.mstep:
                    start_new_classifiers(model)
            problems = {sid: self._problem(sentence, s, model=model) for sid, s in scenes.items()}
            q, used = None, score
            if self.mstep and score == "epig":
                q = best_question_in_pool(model, problems, scenes, exclude=exclude, seed=self.seed)
            if self.mstep and q is None:   # the answer's entropy at the refitted classifiers (docs/serve.md)
                q, used = best_question_by_answer_entropy(model, problems, scenes, exclude=exclude), "entropy"
            if q is None:    # no M-steps, or readings that are not conjunctions: the exact gain
                forms = {sid: reading_logits(model, scenes[sid], problems[sid]) for sid in sids} if self.mstep else None
                q, used = best_question_among(problems, "exact", exclude=exclude, form_logits=forms), "exact"
            else:
                prior = problems[scene.id].log_prior.detach().double().exp()
                q["prior_entropy_bits"] = entropy_bits(prior / prior.sum())
            where = "" if q["scene"] == scene.id else f"In scene {q['scene']}: "
            q.update(sentence=sentence, pool=sids, proposed_scene=q["scene"] != scene.id, score=used,
                     question=f"{where}Is {q['object']} one of \u201c{sentence}\u201d?")
            return q

    def answer(self, sentence: Any, scene_id: Any, object_id: Any, yes: Any) -> dict[str, Any]:
        """The answer to an "ask me" question, taught as a lesson about that one object."""
        if not isinstance(yes, bool):
            raise RequestError("'answer' should be true (yes) or false (no)")
        if not isinstance(object_id, str):
            raise RequestError("'object' should be an object id")
        return self.teach(sentence, scene_id, [object_id] if yes else [], known=[object_id])

    # ------------------------------------------------------------------ comparing
    def compare(self, sentence: Any, scene_id: Any, objects: Any = None,
                specs: Sequence[str] = ("exact", "enum", "mcsat:num_samples=300,exact_components=false"),
                sample_counts: Sequence[int] = (25, 50, 100, 200, 400)) -> dict[str, Any]:
        """Strategies side by side on the sentence and scene, ``G`` the clicked objects (or the
        current selection when none are clicked), plus the sampler's error against samples."""

        sentence = self._sentence(sentence)
        if not isinstance(specs, (list, tuple)) or not specs or len(specs) > 6 or \
                not all(isinstance(s, str) and 0 < len(s) <= 200 for s in specs):
            raise RequestError("'specs' should be 1 to 6 strategy specs such as \"mcsat:num_samples=300\"")
        try:
            counts = [int(n) for n in sample_counts]
        except (TypeError, ValueError):
            raise RequestError("'samples' should be a list of whole numbers") from None
        if len(counts) > 8 or any(n < 1 or n > 20000 for n in counts):
            raise RequestError("up to 8 sample counts, each between 1 and 20000")
        for s in specs:
            if parse_strategy_spec(s)[1].get("num_samples", 0) > 20000:
                raise RequestError("at most 20000 samples per strategy")
        with self.lock:
            scene = self.scene(scene_id)
            target = self._objects(scene, objects)
            if not objects:
                target = self.look(sentence, scene.id)["selected"]
            problem = self._problem(sentence, scene, target=target)
            rows = [r.to_json() for r in compare_strategies(problem, list(specs), reference="exact")]
            curve, base = [], None
            samplers = [s for s in specs if parse_strategy_spec(s)[0].lower() == "mcsat"]
            if samplers and counts:
                base, opts = parse_strategy_spec(samplers[0])
                opts.pop("num_samples", None)
                try:
                    curve = error_vs_samples(problem, counts, base=base, reference="exact", **opts)
                except GalError as exc:
                    curve = [{"error": str(exc)}]
            return {"sentence": sentence, "scene": scene.id, "target": target,
                    "logical_forms": [str(z) for z in problem.logical_forms],
                    "classifiers": list(problem.classifiers), "object_ids": list(problem.object_ids),
                    "results": rows, "curve": curve, "curve_sampler": samplers[0] if samplers else None}
