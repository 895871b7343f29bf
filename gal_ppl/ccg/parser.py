"""The probabilistic CCG semantic parser: ``P(z | x)`` over a beam of logical forms.

``P(z | x) = Σ_{d ⇒ z} exp(θ·φ(x,d)) / Σ_{d'} exp(θ·φ(x,d'))`` where the sums run over the
derivations the beam retains (Kwiatkowski et al. 2011, eq. 1; Matuszek et al. 2012, eq. 1's
``P(z|x)``). Derivations reaching the same canonical logical form are summed (logsumexp)
before normalising. The scores come from :mod:`gal_ppl.ccg.chart` (or a cached chart
rescored, :mod:`gal_ppl.ccg.cache`); :class:`~gal_ppl.ccg.result.ParseResult` recomputes
them with torch from each derivation's feature indices, so autograd reaches
``parser.weights`` even after the weight vector grows.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from types import MappingProxyType

import numpy as np
import torch

from gal_ppl.ccg.cache import SEEN, TOO_LARGE, CachedChart, ChartCache
from gal_ppl.ccg.chart import ChartTooLarge, Item, build_chart, cky, score_roots
from gal_ppl.ccg.chart_core import PlanCache, parse_compiled, parser_core
from gal_ppl.ccg.io import load_parser, save_parser
from gal_ppl.ccg.learn import fit_supervised
from gal_ppl.ccg.lexicon import EMPTY_TEMPLATES, FactoredLexicon, Lexeme, make_template
from gal_ppl.ccg.model import FeatureIndex, root_feature_names
from gal_ppl.ccg.parse_batch import ParseBatch, parse_many
from gal_ppl.ccg.parser_lexicon import ParserLexicon
from gal_ppl.ccg.result import Derivation, ParseResult
from gal_ppl.ccg.spelling import spelt
from gal_ppl.ccg.tokens import tokenize
from gal_ppl.errors import GalError
from gal_ppl.estimator import Estimator, learned_alias, renamed_argument
from gal_ppl.logic import Expr

__all__ = ["Derivation", "ParseResult", "Parser", "tokenize"]

class Parser(ParserLexicon, Estimator):
    """A FUBL-style probabilistic CCG parser with a factored lexicon.

    An estimator of scikit-learn's contract (:mod:`gal_ppl.estimator`): hyperparameters are
    stored as given and read back by :meth:`get_params`; :meth:`fit` learns the lexicon and
    weights from (sentence, logical form) pairs (see :mod:`gal_ppl.ccg.learn`), in ``passes``
    shuffled passes seeded by ``seed``; the learned state ends in ``_`` (``lexicon_``,
    ``features_``, ``constant_types_``, ``fit_stats_``; the older names without ``_`` stay
    as aliases of the same objects). ``beam`` is the number of
    distinct logical forms a parse returns (the paper's top-N); ``span_beam`` the number of
    derivations each span of the chart keeps *per category* (None: ``beam``). 5 and 10 per
    category gave the same validation F1 after online EM on ``toys`` (0.898 and 0.894 after
    six passes, ``benchmarks/learner_validation.py --settings "k=3,span=5" "k=3,span=10"``);
    5 is faster. The lexicon's edits (``add_constant``, ``add_template``, ``add_lexeme``) and
    :attr:`version` come from :class:`~gal_ppl.ccg.parser_lexicon.ParserLexicon`.
    ``learning_rate`` and ``decay`` set the supervised schedule
    ``learning_rate / (1 + decay·t)`` (``lr`` is the old name of ``learning_rate``, still
    accepted with a :class:`DeprecationWarning`). ``cache_size`` bounds the sentences whose
    unpruned chart is kept and re-pruned
    with the current weights on the next parse, exactly (:mod:`gal_ppl.ccg.cache`); 0, the
    default, turns the cache off: on the toys sentences it costs more than it saves
    (``benchmarks/parser_speed.py``, docs/parser.md). With the compiled chart core a sentence's
    weight-free part (its plan) is kept while the lexicon stands, and a parse whose beam arrays
    are the last parse's shares that result (:mod:`gal_ppl.ccg.chart_core`).

    Example::

        parser = Parser(passes=10).fit([("this is a red cube", "λx.color(x,red) ∧ shape(x,cube)"), ...])
        result = parser.parse("the red block", beam=10)
        result.logical_forms[0], result.log_probs().exp()
    """

    def __init__(self, beam: int = 10, max_ngram: int = 2, max_tokens: int = 25, max_slots: int = 1,
                 init_scale: float = 2.0, learning_rate: float = 0.1, decay: float = 1e-5,
                 induction_beam: int = 40, span_beam: int | None = 5, cache_size: int = 0,
                 lr: float | None = None, passes: int = 10, seed: int = 0, spelling: bool = False):
        if not isinstance(spelling, bool):
            raise GalError(f"spelling must be True or False, got {spelling!r}")
        if lr is not None:
            renamed_argument("Parser", "lr", "learning_rate")
            learning_rate = lr
        self.beam = beam
        self.span_beam = span_beam  # items kept per category in each span (None: the beam)
        self.max_ngram = max_ngram
        self.max_tokens = max_tokens
        self.max_slots = max_slots
        self.init_scale = init_scale
        self.learning_rate = learning_rate
        self.decay = decay
        self.induction_beam = induction_beam
        self.cache_size = cache_size
        self.passes = passes
        self.seed = seed
        self.spelling = spelling    # unknown words read as the known word one edit away (ccg/spelling.py)
        self._plans = PlanCache()   # the compiled chart's weight-free part of each sentence (chart_core)
        self._version = 0           # bumped by every change of lexicon, constants, templates (see version)
        self._version_size = 0      # ... and of the feature count, when version is read
        self._spelling_vocab: tuple = (None, frozenset())  # (version, vocabulary()) for spelling
        self._chart_cache = ChartCache(cache_size)
        self._root_cache: dict[int, tuple[Expr, tuple[int, ...]]] = {}  # id(form) -> (form, root features)
        self._root_cache_size = -1  # ... valid while the feature set has this size
        self._entries: dict[tuple[str, ...], list] = {}  # words -> lexical items without scores
        self._entries_version = -1
        self._skips: dict[str, tuple[int, ...]] = {}     # word -> skip features
        self._skips_size = -1
        self._w_of: torch.Tensor | None = None  # the weight tensor (and version) _w_list holds
        self._w_version = -1
        self._w_copy: np.ndarray | None = None   # ... its values as a numpy copy
        self._w_list: list[float] = []            # ... and as Python floats
        self._w_view: tuple | None = None         # (weight tensor, its data pointer, a numpy view): chart_core
        self._sentences: dict[str, tuple] = {}    # sentence -> (tokens, words cut, reason): parse
        self.lexicon_ = FactoredLexicon()
        self.features_ = FeatureIndex()
        self.constant_types_: dict[str, str] = {}
        self._lex_feat: list[int] = []
        self._tmpl_feat: list[int] = []
        self._item_feat: dict[tuple[int, int], int] = {}
        self._fits: dict[int, list[int]] = {}
        self._skip = self.features_.add("skip")
        self._dup = self.features_.add("dup_constant")
        for cat, lf in EMPTY_TEMPLATES:
            self.add_template(make_template(cat, lf))
        self.fit_stats_: dict = {}

    def __getstate__(self):  # copies and pickles rebuild the weight list, the plans and the entry memo
        state = dict(self.__dict__)
        state.update(_w_of=None, _w_version=-1, _w_copy=None, _w_list=[], _plans=None, _w_view=None,
                     _entries={}, _entries_version=-1)
        return state

    def __setstate__(self, state):
        self.__dict__.update(_w_of=None, _w_version=-1, _w_copy=None, _w_list=[], _w_view=None, _sentences={},
                             _version_size=-1, _spelling_vocab=(None, frozenset()))
        self.__dict__.update(state)
        for gone in ("reuse_size", "_reuse"):  # a parser pickled with the beam reuse (removed)
            self.__dict__.pop(gone, None)
        self._plans = PlanCache()
        self._entries_version = -1  # rebuilt from the lexicon, whose forms are the shared ones

    _renamed = MappingProxyType({"lr": "learning_rate"})
    #: the old name of :attr:`learning_rate` (reads and writes it)
    lr = learned_alias("learning_rate", "The old name of :attr:`learning_rate`.")
    lexicon = learned_alias("lexicon_")
    constant_types = learned_alias("constant_types_")

    # ------------------------------------------------------------------ weights
    @property
    def features_(self) -> FeatureIndex:
        """The feature index (names and the weight vector θ), learned by :meth:`fit`."""
        return self._features

    @features_.setter
    def features_(self, index: FeatureIndex) -> None:
        self._features = index
        self._version += 1

    features = learned_alias("features_")

    @property
    def weights(self) -> torch.Tensor:
        return self.features_.weights

    @weights.setter
    def weights(self, w: torch.Tensor):
        if w.shape != (len(self.features_),):
            raise GalError(f"weights must have shape ({len(self.features_)},), got {tuple(w.shape)}")
        self.features_.weights = w

    # ------------------------------------------------------------------ scoring (chart.Scorer)
    def _weight_list(self) -> list[float]:
        """The weights as Python floats (``features.value_list()``'s values), kept up to date in
        place: an online step changes a few dozen of thousands of weights, so after one only the
        entries whose bits changed are rewritten, instead of converting the whole vector again."""
        w = self.features_.weights
        if w is self._w_of and w._version == self._w_version:
            return self._w_list
        t = w.detach()
        if t.dtype is not torch.float64 or t.device.type != "cpu":
            t = t.to(torch.float64).cpu()
        now = t.numpy()
        old = self._w_copy
        changed = None
        if old is not None and old.shape == now.shape:
            changed = (now.view(np.int64) != old.view(np.int64)).nonzero()[0]  # bits: -0.0 and NaN too
        if changed is None or len(changed) > 512:
            self._w_copy = now.copy()
            self._w_list = self._w_copy.tolist()
        elif len(changed):
            vals = now[changed]
            old[changed] = vals
            lst = self._w_list
            for k, v in zip(changed.tolist(), vals.tolist()):
                lst[k] = v
        self._w_of, self._w_version = w, w._version
        return self._w_list

    def _weight_array(self) -> np.ndarray:
        """The weights as a float64 numpy array, kept up to date in place as :meth:`_weight_list`
        (read it at once: the next change of weights overwrites it)."""
        self._weight_list()
        return self._w_copy

    def weights_buffer(self) -> np.ndarray:
        """The weights as a float64 array for the compiled chart core to read during a parse:
        the weight tensor's own memory when it is a contiguous float64 CPU tensor (no copy; the
        view is kept while the tensor and its storage are the same), else a copy kept up to date
        in place (read it at once: the next change of weights overwrites it)."""
        w = self.features_.weights
        held = self._w_view
        if held is not None and held[0] is w and held[1] == w.data_ptr():
            return held[2]
        try:
            a = w.detach().numpy()
        except (TypeError, RuntimeError):  # not on the CPU, or not a plain tensor
            return self._weight_array()
        if a.dtype != np.float64 or not a.flags.c_contiguous:
            return self._weight_array()
        self._w_view = (w, w.data_ptr(), a)
        return a

    def lexical_items(self, words: tuple[str, ...], keep: Callable[[Lexeme], bool] | None = None):
        """The lexical items of ``words``: ``(category, lf, score, features, label)`` for every
        lexeme of these words (that ``keep`` accepts) in every template it fits."""
        w = self._weight_list()
        out = []
        for cat, lf, f, label in self.lexical_entries(words):
            if keep is not None and not keep(label[1]):
                continue
            out.append((cat, lf, w[f[0]] + w[f[1]] + w[f[2]], f, label))
        return out

    def skip_item(self, word: str):
        w = self._weight_list()
        f = self.skip_features(word)
        if len(f) == 1:
            return w[f[0]], f
        return w[f[0]] + w[f[1]], f

    def skip_features(self, word: str) -> tuple[int, ...]:
        """The features of skipping ``word`` (``skip``, and ``skipw`` when the word has one)."""
        if self._skips_size != len(self.features_):  # a skipw feature may have been added
            self._skips, self._skips_size = {}, len(self.features_)
        f = self._skips.get(word)
        if f is None:
            j = self.features_.get(f"skipw\t{word}")
            f = self._skips[word] = (self._skip,) if j is None else (self._skip, j)
        return f

    @property
    def dup_index(self) -> int:
        """The index of the ``dup_constant`` feature (two items sharing a constant combined)."""
        return self._dup

    @property
    def plan_cache(self) -> PlanCache:
        """The compiled chart's weight-free part of each sentence parsed
        (:class:`~gal_ppl.ccg.chart_core.PlanCache`)."""
        return self._plans

    def dup_feature(self):
        return self._weight_list()[self._dup], (self._dup,)

    def root_features(self, z: Expr):
        """The root features of form ``z`` that exist (:func:`~gal_ppl.ccg.model.root_feature_names`)."""
        if len(self.features_) != self._root_cache_size:  # new features may now exist
            self._root_cache, self._root_cache_size = {}, len(self.features_)
        got = self._root_cache.get(id(z))  # by identity (the object is held): the chart asks for shared forms
        if got is None or got[0] is not z:
            found = (self.features_.get(name) for name in root_feature_names(z))
            got = self._root_cache[id(z)] = (z, tuple(j for j in found if j is not None))
        feats = got[1]
        w = self._weight_list()
        s = 0  # as sum() adds: 0 + w[a] + w[b] ...
        for j in feats:
            s += w[j]
        return s, feats

    # ------------------------------------------------------------------ parsing
    def parse(self, sentence: str, beam: int | None = None) -> ParseResult:
        """The top logical forms of ``sentence``; never raises for unknown words or punctuation.

        An empty sentence (no words) or one whose every word is skipped gives a result with no
        logical forms and ``reason`` saying why. Past ``max_tokens`` words the rest are skipped
        unparsed (listed in ``skipped``), which bounds the time per sentence. A sentence parsed
        before with the same lexicon is rescored from its cached chart when that gives exactly
        the fresh parse (:mod:`gal_ppl.ccg.cache`).
        """
        if not isinstance(sentence, str):
            raise GalError(f"a sentence must be a string, not {type(sentence).__name__}")
        beam = self.beam if beam is None else int(beam)
        if beam < 1:
            raise GalError(f"beam must be at least 1, got {beam}")
        cut, rest, reason = self.prepare(sentence)
        if not cut:
            return ParseResult(self, sentence, [], [], reason="empty sentence: no words to parse")
        if self.cache_size <= 0 and parser_core() == "compiled":
            done = parse_compiled(self, sentence, cut, self.span_beam or beam, beam,
                                  max(self.lexicon_.max_words, 1), reason, rest)
            if done is not None:
                return done
        tokens = list(cut)
        roots, scores = self._roots(tokens, beam)
        return ParseResult(self, sentence, tokens, roots, reason=reason, truncated=rest, scores=scores)

    def parse_many(self, sentences: Sequence[str], beam: int | Sequence[int] | None = None) -> ParseBatch:
        """:meth:`parse` of every sentence (``beam`` one for all or one per sentence), as one
        :class:`~gal_ppl.ccg.parse_batch.ParseBatch`: the same beams, their arrays flat for
        the minibatch and each :class:`ParseResult` made only when asked for."""
        one = beam is None or isinstance(beam, int)
        beams = [int(self.beam if beam is None else beam)] * len(sentences) if one else [int(b) for b in beam]
        if len(beams) != len(sentences) or any(not isinstance(s, str) for s in sentences) or min(beams, default=1) < 1:
            raise GalError(f"parse_many takes sentences (strings) and one beam >= 1 or one per sentence, got "
                           f"{len(sentences)} sentences and beams {beams[:5]}")
        return parse_many(self, sentences, beams)

    def prepare(self, sentence: str) -> tuple[tuple[str, ...], list[str], str | None]:
        """``sentence``'s tokens up to ``max_tokens``, the rest, and why they were cut (kept per sentence)."""
        got = self._sentences.get(sentence)
        key = (self.max_tokens, self.version if self.spelling else None)
        if got is None or got[3] != key:
            if len(self._sentences) > 50_000:
                self._sentences.clear()
            tokens = self._spelt(tokenize(sentence)) if self.spelling else tokenize(sentence)
            rest, cut = tokens[self.max_tokens:], tuple(tokens[:self.max_tokens])
            reason = f"sentence has {len(tokens)} words; words after {self.max_tokens} skipped" if rest else None
            got = self._sentences[sentence] = (cut, rest, reason, key)
        return got[0], got[1], got[2]

    def _spelt(self, tokens: list[str]) -> list[str]:
        """:func:`~gal_ppl.ccg.spelling.spelt` against this parser's vocabulary (kept per :attr:`version`)."""
        if self._spelling_vocab[0] != self.version:
            self._spelling_vocab = (self.version, frozenset(self.vocabulary()))
        return spelt(tokens, self._spelling_vocab[1], lambda t: bool(self.lexical_entries((t,))))

    def _roots(self, tokens: list[str], beam: int) -> tuple[list[Item], list[float] | None]:
        """The root derivations of the ``beam`` best forms (and their scores when rescored):
        from the sentence's cached unpruned chart when that is exact, else a fresh chart."""
        span_beam = self.span_beam or beam
        max_words = max(self.lexicon_.max_words, 1)
        cache = self._chart_cache
        if cache.max_entries != self.cache_size:  # cache_size was changed after construction
            cache.max_entries = self.cache_size
            cache.clear()
        key = (tuple(tokens), max_words, self._version, id(self.features_), len(self.features_))
        entry = cache.get(key) if self.cache_size > 0 else None
        if entry is SEEN:  # the second parse with this lexicon: record the unpruned chart
            created: dict[int, int] = {}
            try:
                chart = build_chart(tokens, self, None, max_words=max_words, limit=cache.max_items,
                                    created=created)
            except ChartTooLarge:
                entry = TOO_LARGE
                cache.stats["too_large"] += 1
            else:
                roots = score_roots(chart.cells.get((0, len(tokens)), ()), self)
                entry = CachedChart(chart, roots, len(tokens), created)
                cache.stats["recorded"] += 1
            cache.put(key, entry)
        if isinstance(entry, CachedChart):
            got = entry.rescore(self.features_.values(), span_beam, beam)
            if got is not None:
                cache.stats["hits"] += 1
                return got
            cache.stats["ties"] += 1
        elif entry is None and self.cache_size > 0:
            cache.put(key, SEEN)  # a sentence parsed once (evaluation, induction) is not recorded
        cache.stats["fresh"] += 1
        return cky(tokens, self, span_beam, max_words=max_words, forms=beam), None

    def chart(self, tokens: list[str], beam: int, *, temporary: dict[tuple[str, ...], list] | None = None,
              keep: Callable[[Lexeme], bool] | None = None, allow_duplicates: bool = True,
              max_words: int | None = None) -> list[Item]:
        """A fresh CKY run over ``tokens`` with ``beam`` items per span category, returning the
        root derivations of the ``beam`` best forms, best first (never cached).

        ``temporary`` is a scratch lexicon for this parse only, as Cornell SPF passes a
        temporary lexicon to ``parse``: ``{words: [(lexeme, score), ...]}``, each lexeme
        usable in every template it fits, scored ``score`` plus the template's weight.
        ``keep`` filters the parser's own lexemes; ``allow_duplicates=False`` forbids
        combining two items that share a constant (both used by lexical induction).
        """
        scorer = self if temporary is None and keep is None else _ScratchScorer(self, temporary or {}, keep)
        max_words = max(self.lexicon_.max_words, 1) if max_words is None else max_words
        return cky(tokens, scorer, beam, max_words=max_words, allow_duplicates=allow_duplicates)

    @property
    def cache_stats(self) -> dict[str, int]:
        """Parses answered by rescoring a cached chart (``hits``) or parsed afresh (``fresh``),
        charts recorded, too large to record, rescorings declined for a tie, and the entries
        held now (see :class:`~gal_ppl.ccg.cache.ChartCache`)."""
        return dict(self._chart_cache.stats, entries=len(self._chart_cache))

    # ------------------------------------------------------------------ learning and i/o
    def fit(self, pairs, passes: int | None = None, learning_rate: float | None = None,
            seed: int | None = None, lr: float | None = None) -> Parser:
        """Supervised learning from (sentence, logical form) pairs; see :mod:`gal_ppl.ccg.learn`.

        The schedule is the constructor's (``passes``, ``learning_rate``, ``decay``, ``seed``).
        Passing ``passes``, ``learning_rate`` (``lr``) or ``seed`` here still overrides them for
        this fit, with a :class:`DeprecationWarning`: set them with the constructor or
        :meth:`set_params` instead."""
        given = {k: v for k, v in (("passes", passes), ("learning_rate", learning_rate), ("seed", seed),
                                   ("lr", lr)) if v is not None}
        if given:
            warnings.warn(f"Parser.fit({', '.join(f'{k}=' for k in given)}...) is deprecated: fit takes "
                          "data; give the schedule to Parser(...) or set_params", DeprecationWarning,
                          stacklevel=2)
        rate = learning_rate if learning_rate is not None else lr if lr is not None else self.learning_rate
        fit_supervised(self, pairs, passes=self.passes if passes is None else passes, learning_rate=rate,
                       seed=self.seed if seed is None else seed)
        return self

    def save(self, directory) -> None:
        save_parser(self, directory)

    @classmethod
    def load(cls, directory) -> Parser:
        return load_parser(directory, cls)


class _ScratchScorer:
    """The parser's scorer with a temporary lexicon added and its own lexemes filtered, for
    one chart (lexical induction); the parser itself is not changed."""

    def __init__(self, parser: Parser, temporary: dict[tuple[str, ...], list], keep=None):
        self.parser, self.temporary, self.keep = parser, temporary, keep

    def lexical_items(self, words: tuple[str, ...]):
        p = self.parser
        out = p.lexical_items(words, self.keep)
        w = p.features_.values()
        for lex, score in self.temporary.get(words, ()):
            for ti, t in enumerate(p.lexicon_.templates):
                if p.lexicon_.fits(lex, t, p.constant_types_):
                    out.append((t.category, t.instantiate(lex.constants), score + w[p._tmpl_feat[ti]],
                                (p._tmpl_feat[ti],), ("lex", lex, t)))
        return out

    def skip_item(self, word: str):
        return self.parser.skip_item(word)

    def dup_feature(self):
        return self.parser.dup_feature()

    def root_features(self, z: Expr):
        return self.parser.root_features(z)
