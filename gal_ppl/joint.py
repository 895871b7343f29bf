"""The learned parameters of the joint model: a CCG parser and a classifier bank.

:class:`JointModel` turns a sentence and a scene into a :class:`GroundingProblem` (the
beam with ``log P(z|x)`` and the classifier logits of every object), which the Pyro stories
and inference strategies then take. It is also what ``gal bootstrap`` and ``gal train`` write
to a model folder (:mod:`gal_ppl.model_files`)::

    MODEL/
      model.json              format, attributes, extractor, beam, seeds and config of how it
                              was made, the tensor file's name and SHA-256
      parser/parser.json      the parser's structure (lexicon, features, hyperparameters)
      classifiers.json        the bank's structure (classifiers, channels, hyperparameters)
      parameters.safetensors  every number, under the param-store names of gal_ppl.params

Its parameters are leaves of Pyro's param store (:mod:`gal_ppl.params`): :meth:`JointModel.load`
puts them there, the parser and the bank reading them (one copy), and :meth:`JointModel.save`
writes that state.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
import torch

from gal_ppl.ccg import Parser
from gal_ppl.data.files import atomic_write_json, current_umask, read_json
from gal_ppl.data.model import Scene
from gal_ppl.data.outputs import (
    OutputError,
    clean_litter,
    litter_name,
    newest_old,
    output_lock,
    recover,
    swap_in,
    write_marker,
)
from gal_ppl.data.schema import check_model_files
from gal_ppl.errors import DataError, GalError
from gal_ppl.grounding import GroundingProblem
from gal_ppl.grounding.problem import target_mask
from gal_ppl.grounding.selection import predict_selection
from gal_ppl.logic import classifiers_of, relations_of
from gal_ppl.model_files import read_parts, write_parts
from gal_ppl.params import PARSER_PARAM, register_parameters, release_parameters
from gal_ppl.perception import ClassifierBank
from gal_ppl.protocols import ClassifierBankLike, ParseResultLike, ParserLike, PredictionLike, StrategyLike

__all__ = ["MODEL_FORMAT", "MODEL_VERSION", "JointModel", "Selection", "UnknownClassifierError", "form_symbols",
           "scene_features"]

MODEL_FORMAT = "gal-ppl-model"
MODEL_VERSION = 2
#: format 1: parser/weights.pt and classifiers.pt, still read (gal_ppl.model_files)
MODEL_VERSIONS = (1, 2)


class UnknownClassifierError(GalError):
    """A logical form names a constant that no classifier of the bank implements."""


def scene_features(scene: Scene, channels: Sequence[str]) -> dict[str, torch.Tensor]:
    """Stack the objects' feature vectors of each channel into ``(|O|, D)`` float tensors.

    Pair channels (``"relation"``, or any the scene has ``pair_features`` of) are left out:
    relation classifiers read ``scene.pair_features`` (:meth:`JointModel.problem`)."""
    if not scene.objects:
        raise DataError(f"scene {scene.id!r} has no objects")
    out = {}
    for ch in channels:
        if ch == "relation" or ch in scene.pair_features:
            continue
        rows = []
        for o in scene.objects:
            if ch not in o.features:
                raise DataError(f"object {o.id!r} of scene {scene.id!r} has no {ch!r} features "
                                "(featurise the dataset first)")
            rows.append(np.asarray(o.features[ch], dtype=np.float32))
        out[ch] = torch.from_numpy(np.stack(rows))
    return out


@lru_cache(maxsize=65536)
def form_symbols(z: Any) -> tuple[frozenset[str], frozenset[str]]:
    """The classifiers and the binary relations a logical form reads, once per form (the
    forms are hashable values and recur from beam to beam; finding these walks the form)."""

    return classifiers_of(z), frozenset(name for name, arity in relations_of(z) if arity == 2)


@lru_cache(maxsize=16384)
def _beam_symbols(forms: tuple[Any, ...]) -> tuple[tuple[str, ...], tuple[str, ...]]:
    """The sorted classifiers and binary relations a beam reads."""
    symbols = [form_symbols(z) for z in forms]
    return (tuple(sorted(frozenset().union(*(c for c, _ in symbols)))),
            tuple(sorted(frozenset().union(*(r for _, r in symbols)))))


@dataclass(frozen=True)
class Selection:
    """What :meth:`JointModel.select` answers: the problem (detached), the strategy's
    prediction ``G* = argmax_G P(G | x, O)`` and the parse the problem was made from.

    The prediction's fields (``selected``, ``prob``, ``log_prob``, ``z``, ``marginals``,
    ``method``, ``diagnostics``) read through, as ``select`` returned the prediction before."""

    problem: GroundingProblem
    prediction: PredictionLike
    parse: ParseResultLike

    @property
    def selected(self) -> list[str]:
        return self.prediction.selected

    @property
    def prob(self) -> float:
        return self.prediction.prob

    @property
    def log_prob(self) -> float:
        return self.prediction.log_prob

    @property
    def z(self) -> torch.Tensor:
        return self.prediction.z

    @property
    def marginals(self) -> torch.Tensor | None:
        return self.prediction.marginals

    @property
    def method(self) -> str:
        return self.prediction.method

    @property
    def diagnostics(self) -> dict[str, Any]:
        return self.prediction.diagnostics

    def beam(self, top: int | None = None) -> list[dict[str, Any]]:
        """The beam, most probable first (at most ``top`` forms): ``logical_form``,
        ``p_z_given_x`` (``P(z | x)``) and ``p_z_given_selection`` (``P(z | x, O, G*)``)."""
        prior = self.problem.log_prior.detach().double().exp()
        order = torch.argsort(prior, descending=True)[:top].tolist()
        return [{"logical_form": str(self.problem.logical_forms[i]), "p_z_given_x": float(prior[i]),
                 "p_z_given_selection": float(self.prediction.z[i])} for i in order]

    def object_marginals(self) -> dict[str, float] | None:
        """``{object: P(o ∈ G | x, O)}``, or None when the strategy gives no marginals."""
        m = self.prediction.marginals
        if m is None:
            return None
        return {o: float(p) for o, p in zip(self.problem.object_ids, m.detach().double().tolist(), strict=True)}

    def top_form(self) -> Any:
        """The logical form of largest ``P(z | x)``."""
        return self.problem.logical_forms[int(torch.argmax(self.problem.log_prior))]


@dataclass(init=False)
class JointModel:
    """Parser + classifier bank + how they were made (feature extractor, beam, config).

    A classifier's channel lives in one place, the bank (``bank.channel_of``);
    :attr:`attributes` is a read-only view of it. ``attributes`` given to the constructor
    (as :meth:`load` reads it from ``model.json``) must agree with the bank, and the parser's
    type of every classifier constant must be its channel: a model that disagrees with
    itself is refused (:class:`~gal_ppl.errors.GalError` naming the classifier).
    """

    parser: ParserLike               # gal_ppl.ccg.Parser
    bank: ClassifierBankLike         # gal_ppl.perception.ClassifierBank
    extractor: str = "fast"
    beam: int = 10
    config: dict[str, Any] = field(default_factory=dict)

    def __init__(self, parser: ParserLike, bank: ClassifierBankLike, attributes: Mapping[str, str] | None = None,
                 extractor: str = "fast", beam: int = 10, config: dict[str, Any] | None = None):
        self.parser, self.bank = parser, bank
        #: the param-store leaves this model was last registered or loaded with, by name
        #: (gal_ppl.params.register_parameters): the tensors its parser and bank read
        self.param_leaves: dict[str, torch.Tensor] = {}
        self.extractor, self.beam = extractor, beam
        self.config = {} if config is None else config
        for name, channel in (attributes or {}).items():
            have = bank.channel_of.get(name)
            if have != channel:
                raise GalError(f"attribute {name!r} is declared {channel!r} but the classifier bank "
                               + (f"has it on channel {have!r}" if have else "has no such classifier"))
        types = getattr(parser, "constant_types", None) or {}
        for name, channel in bank.channel_of.items():
            # a relation's constant is typed "relation" (a binary predicate) whatever the data
            # set calls the pair channel its classifier reads
            if name in types and types[name] != channel and types[name] != "relation":
                raise GalError(f"classifier {name!r} is on channel {channel!r} in the bank but the "
                               f"parser types its constant {types[name]!r}")

    @property
    def attributes(self) -> Mapping[str, str]:
        """Classifier name -> channel: a read-only view of ``bank.channel_of``."""
        return MappingProxyType(self.bank.channel_of)

    # ------------------------------------------------------------------ problems
    def problem(self, sentence: str, scene: Scene, target: Sequence[str] | None = None,
                beam: int | None = None, features: dict[str, torch.Tensor] | None = None,
                parse: ParseResultLike | None = None, skipped: bool = True) -> GroundingProblem | None:
        """The object-selection problem of ``sentence`` about ``scene``.

        ``info["skipped"]`` lists the words the top form's best derivation skips; with
        ``skipped=False`` it is left out (finding that derivation is a tenth of an
        evaluation's cost, and :func:`~gal_ppl.evaluation.evaluate_model` never reads it).

        Returns ``None`` when the parser's beam is empty (nothing in the sentence could be
        parsed into a logical form): such a sentence selects nothing.

        Relational forms (``λx.∃y.left_of(x,y) ∧ color(y,red)``) also get
        ``relations`` (the binary atoms' names that some form of the beam uses) and
        ``relation_logits[o1, o2, j]``, the logit of ``P(r_j(o1, o2) = 1 | O)`` from the bank's
        relation classifiers on the scene's pair features (``scene.pair_features``).
        """
        result = parse if parse is not None else self.parser.parse(sentence, beam=beam or self.beam)
        forms = list(result.logical_forms)
        if not forms:
            return None
        used, rels = (list(names) for names in _beam_symbols(tuple(forms)))
        missing = [c for c in used + rels if c not in self.bank.channel_of]
        if missing:
            raise UnknownClassifierError(f"no classifier for constant(s) {missing} in the bank")
        if features is None:
            pair_channels = {self.bank.channel_of[r] for r in rels} | set(scene.pair_features) | {"relation"}
            features = scene_features(scene, sorted({self.bank.channel_of[c] for c in used} or
                                                    set(self.bank.channels) - pair_channels))
        for ch, x in features.items():
            want = self.bank.dims_.get(ch)
            if want is not None and x.shape[1] != want:
                raise DataError(f"scene {scene.id!r} has {x.shape[1]}-dimensional {ch!r} features; this "
                                f"model's classifiers take {want} (it was trained on features of the "
                                f"{self.extractor!r} extractor of another version or configuration: "
                                "featurise the data again or retrain)")
        logits = self.bank.logits(features, used) if used else torch.zeros((len(scene.objects), 0))
        log_prior = result.log_probs()
        rel_logits = self._relation_logits(scene, rels).to(log_prior.dtype) if rels else None
        object_ids = scene.object_ids
        info: dict[str, Any] = {"sentence": sentence, "scene": scene.id}
        if skipped:
            info["skipped"] = list(getattr(result, "skipped", []))
        return GroundingProblem(logical_forms=forms, log_prior=log_prior, classifiers=used,
                                logits=logits.to(log_prior.dtype), object_ids=object_ids,
                                target=target_mask(object_ids, target), info=info,
                                relations=rels, relation_logits=rel_logits)

    def problems(self, lessons: Sequence[tuple]) -> list[GroundingProblem | None]:
        """The problems of a minibatch of ``(sentence, scene, target, beam, features)``, as
        :meth:`problem` makes them one at a time, with every classifier logit of the batch
        from **one** :meth:`~gal_ppl.perception.ClassifierBank.logits` call: the objects of
        all scenes stacked per channel, the union of the beams' classifiers as columns. Each
        problem's ``logits`` is its block of that tensor, and ``info["shared_logits"]`` says
        where it lies (``(tensor, first row, columns, the block itself)``), so that
        :class:`~gal_ppl.grounding.batch.ProblemBatch` gathers the padded logits with one
        index instead of one per problem. A lesson without ``features``, or whose beam reads
        relations, goes through :meth:`problem` alone."""
        parts: list[Any] = []
        union: dict[str, int] = {}
        for sentence, scene, target, beam, features in lessons:
            result = self.parser.parse(sentence, beam=beam or self.beam)
            forms = list(result.logical_forms)
            if not forms:
                parts.append(None)
                continue
            used, rels = _beam_symbols(tuple(forms))
            if rels or features is None or not used:
                parts.append(("alone", self.problem(sentence, scene, target=target, beam=beam,
                                                    features=features, parse=result)))
                continue
            missing = [c for c in used if c not in self.bank.channel_of]
            if missing:
                raise UnknownClassifierError(f"no classifier for constant(s) {missing} in the bank")
            for c in used:
                union.setdefault(c, len(union))
            parts.append(("shared", sentence, scene, target, features, result, used))
        shared = [p for p in parts if p is not None and p[0] == "shared"]
        big = None
        if shared:
            names = list(union)
            channels = sorted({self.bank.channel_of[c] for c in names})
            feats = {}
            for ch in channels:
                xs = [p[4].get(ch) for p in shared]
                if any(x is None for x in xs):
                    raise DataError(f"a scene of the minibatch has no {ch!r} features")
                want = self.bank.dims_.get(ch)
                for p, x in zip(shared, xs, strict=True):
                    if want is not None and x.shape[1] != want:
                        raise DataError(f"scene {p[2].id!r} has {x.shape[1]}-dimensional {ch!r} features; "
                                        f"this model's classifiers take {want} (featurise the data again "
                                        "or retrain)")
                feats[ch] = torch.cat(xs) if len(xs) > 1 else xs[0]
            big = self.bank.logits(feats, names)
        out: list[GroundingProblem | None] = []
        row = 0
        for p in parts:
            if p is None:
                out.append(None)
                continue
            if p[0] == "alone":
                out.append(p[1])
                continue
            _, sentence, scene, target, features, result, used = p
            assert big is not None   # made above when any lesson is shared
            m = len(scene.objects)
            cols = [union[c] for c in used]
            block = big[row:row + m]
            logits = block if cols == list(range(big.shape[1])) else block[:, torch.tensor(cols)]
            log_prior = result.log_probs()
            object_ids = scene.object_ids
            logits = logits.to(log_prior.dtype)
            out.append(GroundingProblem(
                logical_forms=list(result.logical_forms), log_prior=log_prior, classifiers=list(used),
                logits=logits, object_ids=object_ids, target=target_mask(object_ids, target),
                info={"sentence": sentence, "scene": scene.id, "skipped": list(getattr(result, "skipped", [])),
                      "shared_logits": (big, row, tuple(cols), logits)}))
            row += m
        return out

    def _relation_logits(self, scene: Scene, rels: Sequence[str]) -> torch.Tensor:
        """``(|O|, |O|, R)`` relation logits from the scene's pair features, one channel at a time."""
        m = len(scene.objects)
        by_channel: dict[str, list[int]] = {}
        for j, r in enumerate(rels):
            by_channel.setdefault(self.bank.channel_of[r], []).append(j)
        cols = []
        for ch, js in by_channel.items():
            if ch not in scene.pair_features:
                raise DataError(f"scene {scene.id!r} has no {ch!r} pair features, which relation "
                                f"classifier(s) {[rels[j] for j in js]} read (featurise the dataset "
                                "again, or give pair features with the scene)")
            x = torch.as_tensor(np.asarray(scene.pair_features[ch], dtype=np.float32))
            if x.shape[:2] != (m, m):
                raise DataError(f"scene {scene.id!r}: {ch!r} pair features have shape {tuple(x.shape)}, "
                                f"expected ({m}, {m}, D) for its {m} objects")
            want = self.bank.dims_.get(ch)
            if want is not None and x.shape[2] != want:
                raise DataError(f"scene {scene.id!r} has {x.shape[2]}-dimensional {ch!r} pair features; "
                                f"this model's relation classifiers take {want}")
            cols.append((js, self.bank.relation_logits(x, [rels[j] for j in js], channel=ch)))
        if len(cols) == 1 and cols[0][0] == list(range(len(rels))):
            return cols[0][1]
        return torch.cat([c for _, c in cols], dim=2)[:, :, torch.argsort(torch.tensor(
            [j for js, _ in cols for j in js]))]

    def select(self, sentence: str, scene: Scene, strategy: StrategyLike, *,
               beam: int | None = None, features: dict[str, torch.Tensor] | None = None,
               parse: ParseResultLike | None = None, skipped: bool = True,
               presuppose: bool = False) -> Selection | None:
        """``argmax_G P(G | x, O)`` under ``strategy``, an inference strategy object (anything
        with ``predict(problem)``, e.g. ``gal_ppl.inference.get_strategy("exact")``): a
        :class:`Selection`, the prediction with the problem it answers (the beam's forms,
        ``log P(z|x)``, the logits) and the parse, or ``None`` for an empty beam.

        The one prediction path: ``gal predict``, :func:`gal_ppl.evaluation.evaluate_model`
        and ``gal serve`` all select through here. ``beam``, ``features``, ``parse`` and
        ``skipped`` are :meth:`problem`'s (a parse or the scene's features made once and reused).

        ``presuppose``: the description refers, so the answer is ``argmax_{G ≠ ∅} P(G | x, O)``
        (:func:`gal_ppl.grounding.selection.predict_selection`; each noun phrase of a coordination refers too).

        The strategy is passed in, not named, so that this layer never imports the inference
        layer above it.
        """
        if not callable(getattr(strategy, "predict", None)):
            raise TypeError(f"select() needs an inference strategy object with predict(problem), "
                            f"got {strategy!r}: use gal_ppl.inference.get_strategy({strategy!r})")
        if parse is None:
            parse = self.parser.parse(sentence, beam=beam or self.beam)
        prob = self.problem(sentence, scene, beam=beam, features=features, parse=parse, skipped=skipped)
        if prob is None:
            return None
        prob = prob.detach()
        with torch.no_grad():
            pred = predict_selection(strategy, prob, presuppose)
            return Selection(problem=prob, prediction=pred, parse=parse)

    # ------------------------------------------------------------------ parameters
    def named_parameters(self) -> dict[str, torch.Tensor]:
        """The learned tensors under their param-store names (the learner puts these very
        objects into Pyro's param store, :func:`gal_ppl.params.register_parameters`)::

            parser.weights              θ
            bank.<classifier>.weight    β_c
            bank.<classifier>.bias      b_c
        """
        out = {"parser.weights": self.parser.weights}
        for c in self.bank.names:
            if c in self.bank.weight:
                out[f"bank.{c}.weight"] = self.bank.weight[c]
                out[f"bank.{c}.bias"] = self.bank.bias[c]
        return out

    # ------------------------------------------------------------------ persistence
    def save(self, root: str | Path, extra: dict[str, Any] | None = None) -> Path:
        """Write the model folder as a whole, with no moment at which neither the old nor the
        new complete model exists: the new folder is written beside ``root`` (``.<name>.tmp-*``),
        the old one renamed aside (``.<name>.old-*``), the new one renamed in, the old removed
        (:func:`gal_ppl.data.outputs.swap_in`; :meth:`load` puts an ``.old-*`` back when a kill
        fell between the renames). Holds the output lock of ``root`` while it writes, and
        removes leftovers of interrupted saves. ``extra`` adds JSON files (name -> document),
        e.g. a learner's checkpoint state."""

        root = Path(root)
        root.parent.mkdir(parents=True, exist_ok=True)
        with output_lock(root):
            recover(root)
            clean_litter(root, all_pids=True)  # we hold the lock: every leftover is stale
            tmp = litter_name(root, "tmp")
            tmp.mkdir()
            os.chmod(tmp, 0o777 & ~current_umask())
            try:
                tensors = write_parts(self, tmp)   # structure in JSON, numbers in one safetensors file
                atomic_write_json(tmp / "model.json", {
                    "format": MODEL_FORMAT, "version": MODEL_VERSION, "attributes": dict(self.attributes),
                    "extractor": self.extractor, "beam": self.beam, "config": self.config, **tensors})
                for name, doc in (extra or {}).items():
                    atomic_write_json(tmp / name, doc)
                write_marker(tmp, "model")
                swap_in(tmp, root)
            except BaseException:
                shutil.rmtree(tmp, ignore_errors=True)
                raise
        return root

    @classmethod
    def load(cls, root: str | Path) -> JointModel:
        """Read a model folder written by :meth:`save`, checking its format version and fields,
        and put its parameters into Pyro's param store (``pyro.get_param_store()``, under the
        names of :mod:`gal_ppl.params`): the loaded model's parser and bank read those very
        tensors, so a change made through the store is the model's. Pyro's store is one
        namespace per process; the last model loaded or registered owns the names (``with
        pyro.get_param_store().scope(): JointModel.load(...)`` keeps a load apart). Folders of
        format 1 load too (:mod:`gal_ppl.model_files`).

        When ``root`` is missing but a complete ``.<name>.old-*`` of it exists (a save killed
        between its two renames), that copy is put back (or read, while another process holds
        the lock)."""

        root = Path(root)
        if not os.path.lexists(root) and root.parent.is_dir():
            try:
                with output_lock(root):
                    recover(root)
            except OutputError:  # a save in progress (or a read-only folder): read the old copy
                root = newest_old(root) or root
        meta_path = root / "model.json"
        if not meta_path.exists():
            raise DataError("not a gal-ppl model folder (no model.json)", path=root)

        check_model_files(root)  # every field's type of its JSON files, naming file and field
        meta = read_json(meta_path)
        if not isinstance(meta, dict) or meta.get("format") != MODEL_FORMAT:
            raise DataError(f"field 'format' should be {MODEL_FORMAT!r}", path=meta_path, field="format")
        version = meta.get("version", 1)
        if version not in MODEL_VERSIONS:
            raise DataError(f"unknown format version {version!r} (this gal-ppl reads "
                            f"{' and '.join(map(str, MODEL_VERSIONS))})", path=meta_path, field="version")
        attributes, extractor = meta.get("attributes", {}), meta.get("extractor", "fast")
        beam, config = meta.get("beam", 10), meta.get("config", {}) or {}
        if not isinstance(attributes, dict) or not all(isinstance(k, str) and isinstance(v, str)
                                                       for k, v in attributes.items()):
            raise DataError("attributes should map names to channels", path=meta_path, field="attributes")
        if not isinstance(extractor, str):
            raise DataError("extractor should be a name", path=meta_path, field="extractor")
        if isinstance(beam, bool) or not isinstance(beam, int) or not 1 <= beam <= 100000:
            raise DataError(f"beam should be a positive integer, got {beam!r}", path=meta_path, field="beam")
        if not isinstance(config, dict):
            raise DataError("config should be an object", path=meta_path, field="config")
        stacked: dict[str, torch.Tensor] = {}
        if version == 1:
            parser, bank = Parser.load(root / "parser"), ClassifierBank.load(root / "classifiers.json")
        else:
            parser, bank, stacked = read_parts(root, meta, Parser, ClassifierBank)
        try:
            model = cls(parser=parser, bank=bank, attributes=dict(attributes), extractor=extractor,
                        beam=beam, config=config)
        except DataError:
            raise
        except GalError as exc:   # the parts of the folder disagree about a classifier's channel
            raise DataError(str(exc), path=meta_path, field="attributes") from exc
        model.param_leaves = {PARSER_PARAM: parser.weights, **stacked}
        register_parameters(model)   # the store holds them; the bank's rows are views of them
        release_parameters(model)    # ... leaves again, sharing the store's memory
        return model
