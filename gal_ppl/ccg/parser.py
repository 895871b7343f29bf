"""The probabilistic CCG semantic parser: ``P(z | x)`` over a beam of logical forms.

``P(z | x) = Σ_{d ⇒ z} exp(θ·φ(x,d)) / Σ_{d'} exp(θ·φ(x,d'))`` where the sums run over the
derivations the beam retains (Kwiatkowski et al. 2011, eq. 1; Matuszek et al. 2012, eq. 1's
``P(z|x)``). Derivations reaching the same canonical logical form are summed (logsumexp)
before normalising. The scores come from :mod:`gal_ppl.ccg.chart`; :class:`ParseResult`
recomputes them with torch from each derivation's feature indices, so autograd reaches
``parser.weights`` even after the weight vector grows.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import torch

from gal_ppl.ccg.chart import Item, cky
from gal_ppl.ccg.lexicon import EMPTY_TEMPLATES, FactoredLexicon, Lexeme, Template, make_template
from gal_ppl.ccg.model import FeatureIndex
from gal_ppl.errors import GalError
from gal_ppl.logic import And, Expr, is_attribute_atom

_TOKEN = re.compile(r"[^\W_]+(?:['\-][^\W_]+)*", re.UNICODE)


def tokenize(sentence: str) -> list[str]:
    """Lower-cased words; punctuation dropped, inner hyphens and apostrophes kept (half-pipe)."""
    return [t.lower() for t in _TOKEN.findall(sentence)]


@dataclass
class Derivation:
    """A derivation tree for display: ``rule`` is ``lex``, ``skip``, ``>``, ``<``, ``>B``, ``<B``."""

    words: tuple[str, ...]
    category: str | None
    logical_form: Expr | None
    rule: str
    children: list["Derivation"] = field(default_factory=list)
    lexeme: Lexeme | None = None
    template: str | None = None

    def to_dict(self) -> dict:
        return {"words": list(self.words), "category": self.category, "rule": self.rule,
                "logical_form": None if self.logical_form is None else str(self.logical_form),
                "lexeme": None if self.lexeme is None else [list(self.lexeme.words), list(self.lexeme.constants)],
                "template": self.template, "children": [c.to_dict() for c in self.children]}

    def draw(self) -> str:
        from gal_ppl.ccg.display import draw_derivation

        return draw_derivation(self)


class ParseResult:
    """The beam for one sentence: distinct canonical logical forms, best first."""

    def __init__(self, parser: "Parser", sentence: str, tokens: list[str], roots: list[Item],
                 reason: str | None = None, truncated: list[str] | None = None):
        self.parser = parser
        self.sentence = sentence
        self.tokens = tokens
        self.reason = reason
        groups: dict[Expr, list[Item]] = {}
        for r in roots:
            groups.setdefault(r.lf, []).append(r)
        order = sorted(groups, key=lambda z: -_lse([d.score for d in groups[z]]))
        self.logical_forms: list[Expr] = order
        self._best = [groups[z][0] for z in order]
        rows, cols = [], []
        self._groups: list[list[int]] = []
        k = 0
        for z in order:
            ids = []
            for d in groups[z]:
                ids.append(k)
                rows += [k] * len(d.feats)
                cols += list(d.feats)
                k += 1
            self._groups.append(ids)
        self._rows = torch.tensor(rows, dtype=torch.long)
        self._cols = torch.tensor(cols, dtype=torch.long)
        self._n = k
        self._truncated = list(truncated or [])
        if not order and reason is None:
            self.reason = "no parse: every word was skipped (no known word)"

    def __len__(self) -> int:
        return len(self.logical_forms)

    @property
    def num_derivations(self) -> int:
        return self._n

    def log_probs(self, weights: torch.Tensor | None = None) -> torch.Tensor:
        """``log P(z_i | x)`` (N,), normalised over the beam; differentiable in the weights."""
        w = self.parser.weights if weights is None else weights
        if not self.logical_forms:
            return torch.zeros(0, dtype=w.dtype)
        scores = torch.zeros(self._n, dtype=w.dtype).index_add(0, self._rows, w[self._cols])
        lse = torch.stack([torch.logsumexp(scores[g], 0) for g in self._groups])
        return lse - torch.logsumexp(lse, 0)

    def probs(self) -> list[float]:
        return self.log_probs().detach().exp().tolist()

    @property
    def skipped(self) -> list[str]:
        """The words the best derivation of the top form skips (all words if there is none)."""
        if not self._best:
            return list(self.tokens) + self._truncated
        return [l.label[1] for l in self._best[0].leaves() if l.is_skip] + self._truncated

    def derivation(self, i: int = 0) -> Derivation:
        """The best derivation of logical form ``i``."""
        if not 0 <= i < len(self._best):
            raise IndexError(f"no logical form {i}: the beam has {len(self._best)}")
        return _to_derivation(self._best[i].kids[0], self.tokens, self.parser)

    def to_dict(self) -> dict:
        probs = self.probs()
        return {"sentence": self.sentence, "tokens": self.tokens, "reason": self.reason,
                "skipped": self.skipped,
                "parses": [{"logical_form": str(z), "ascii": z.to_ascii(), "probability": p}
                           for z, p in zip(self.logical_forms, probs)]}


def _lse(xs: list[float]) -> float:
    m = max(xs)
    import math

    return m + math.log(sum(math.exp(x - m) for x in xs))


def _to_derivation(it: Item, tokens: list[str], parser: "Parser") -> Derivation:
    words = tuple(tokens[it.start:it.end])
    if it.is_skip:
        return Derivation(words, None, None, "skip")
    if it.rule == "lex":
        _, lex, tmpl = it.label
        return Derivation(words, str(it.cat), it.lf, "lex", lexeme=lex, template=tmpl.key)
    kids = [_to_derivation(k, tokens, parser) for k in it.kids]
    if it.rule in ("skip>", "<skip"):  # show skipped words as leaves beside the item
        return Derivation(words, str(it.cat), it.lf, it.rule, kids)
    return Derivation(words, str(it.cat), it.lf, it.rule, kids)


class Parser:
    """A FUBL-style probabilistic CCG parser with a factored lexicon (sklearn-like).

    Hyperparameters are stored as given; :meth:`fit` learns the lexicon and weights from
    (sentence, logical form) pairs (see :mod:`gal_ppl.ccg.learn`). ``beam`` is the number of
    distinct logical forms a parse returns (the paper's top-N); ``span_beam`` the number of
    derivations each span of the chart keeps *per category* (None: ``beam``). 5 and 10 per
    category gave the same validation F1 after online EM on ``toys`` (0.898 and 0.894 after
    six passes, ``benchmarks/learner_validation.py --settings "k=3,span=5" "k=3,span=10"``);
    5 is faster.

    Example::

        parser = Parser().fit([("this is a red cube", "λx.color(x,red) ∧ shape(x,cube)"), ...])
        result = parser.parse("the red block", beam=10)
        result.logical_forms[0], result.log_probs().exp()
    """

    def __init__(self, beam: int = 10, max_ngram: int = 2, max_tokens: int = 25, max_slots: int = 1,
                 init_scale: float = 2.0, lr: float = 0.1, decay: float = 1e-5,
                 induction_beam: int = 40, span_beam: int | None = 5):
        self.beam = beam
        self.span_beam = span_beam  # items kept per category in each span (None: the beam)
        self.max_ngram = max_ngram
        self.max_tokens = max_tokens
        self.max_slots = max_slots
        self.init_scale = init_scale
        self.lr = lr
        self.decay = decay
        self.induction_beam = induction_beam
        self.lexicon = FactoredLexicon()
        self.features = FeatureIndex()
        self.constant_types: dict[str, str] = {}
        self._lex_feat: list[int] = []
        self._tmpl_feat: list[int] = []
        self._item_feat: dict[tuple[int, int], int] = {}
        self._fits: dict[int, list[int]] = {}
        self._skip = self.features.add("skip")
        self._dup = self.features.add("dup_constant")
        for cat, lf in EMPTY_TEMPLATES:
            self.add_template(make_template(cat, lf))
        self.fit_stats_: dict = {}

    # ------------------------------------------------------------------ weights
    @property
    def weights(self) -> torch.Tensor:
        return self.features.weights

    @weights.setter
    def weights(self, w: torch.Tensor):
        if w.shape != (len(self.features),):
            raise GalError(f"weights must have shape ({len(self.features)},), got {tuple(w.shape)}")
        self.features.weights = w

    # ------------------------------------------------------------------ lexicon
    def add_constant(self, name: str, kind: str) -> None:
        """Declare constant ``name`` (e.g. ``NEW0``) of channel ``kind`` (``color``/``shape``)."""
        old = self.constant_types.get(name)
        if old is not None and old != kind:
            raise GalError(f"constant {name!r} is already of type {old!r}, not {kind!r}")
        self.constant_types[name] = kind
        for li, lex in enumerate(self.lexicon.lexemes):  # lexemes waiting for this constant
            if name in lex.constants:
                self._connect_lexeme(li)

    def add_template(self, t: Template) -> int:
        ti, new = self.lexicon.add_template(t)
        if new:
            self._tmpl_feat.append(self.features.add(f"tmpl\t{t.key}"))
            for li in range(len(self.lexicon.lexemes)):
                self._connect(li, ti)
        return ti

    def add_lexeme(self, words: tuple[str, ...], constants: tuple[str, ...], weight: float = 0.0) -> int:
        """Add a lexeme usable in every template that fits it; returns its feature index."""
        words = tuple(w.lower() for w in words)
        if not words or any(not w for w in words):
            raise GalError(f"a lexeme needs one or more non-empty words, got {words!r}")
        unknown = [c for c in constants if c not in self.constant_types]
        if unknown:
            raise GalError(f"unknown constants {unknown}: declare them with add_constant(name, kind)")
        li, new = self.lexicon.add_lexeme(Lexeme(words, tuple(constants)))
        if new:
            self._lex_feat.append(self.features.add(f"lex\t{' '.join(words)}\t{' '.join(constants)}", weight))
            self._connect_lexeme(li)
        return self._lex_feat[li]

    def _connect_lexeme(self, li: int):
        for ti in range(len(self.lexicon.templates)):
            self._connect(li, ti)

    def _connect(self, li: int, ti: int):
        lex, t = self.lexicon.lexemes[li], self.lexicon.templates[ti]
        if (li, ti) in self._item_feat or not self.lexicon.fits(lex, t, self.constant_types):
            return
        self._item_feat[(li, ti)] = self.features.add(f"item\t{li}\t{ti}")
        self._fits.setdefault(li, []).append(ti)

    def known_words(self) -> set[str]:
        """Words some lexeme of the lexicon contains."""
        return {w for lex in self.lexicon.lexemes for w in lex.words}

    def vocabulary(self) -> set[str]:
        """Words of the supervised training sentences (lexeme or not: a word the supervised
        data taught the parser to skip is known to mean nothing) plus :meth:`known_words`."""
        seen = {name.split("\t", 1)[1] for name in self.features.names if name.startswith("skipw\t")}
        return seen | self.known_words()

    def lexeme_weights(self) -> dict[tuple[tuple[str, ...], tuple[str, ...]], float]:
        w = self.features.values()
        return {(l.words, l.constants): float(w[f]) for l, f in zip(self.lexicon.lexemes, self._lex_feat)}

    # ------------------------------------------------------------------ scoring (chart.Scorer)
    def lexical_items(self, words: tuple[str, ...]):
        w = self.features.values()
        out = []
        for li in self.lexicon.lexemes_for(words):
            if self._lex_filter is not None and not self._lex_filter(self.lexicon.lexemes[li]):
                continue
            lf_ = self._lex_feat[li]
            for ti in self._fits.get(li, ()):
                t = self.lexicon.templates[ti]
                f = (lf_, self._tmpl_feat[ti], self._item_feat[(li, ti)])
                out.append((t.category, self.lexicon.item_lf(li, ti), w[f[0]] + w[f[1]] + w[f[2]], f,
                            ("lex", self.lexicon.lexemes[li], t)))
        for cand in self._candidates.get(words, ()):  # lexical induction's scratch lexemes
            lex, score = cand
            for ti, t in enumerate(self.lexicon.templates):
                if self.lexicon.fits(lex, t, self.constant_types):
                    out.append((t.category, t.instantiate(lex.constants), score + w[self._tmpl_feat[ti]],
                                (self._tmpl_feat[ti],), ("lex", lex, t)))
        return out

    def skip_item(self, word: str):
        w = self.features.values()
        j = self.features.get(f"skipw\t{word}")
        if j is None:
            return float(w[self._skip]), (self._skip,)
        return float(w[self._skip] + w[j]), (self._skip, j)

    def dup_feature(self):
        return float(self.features.values()[self._dup]), (self._dup,)

    def root_features(self, z: Expr):
        feats = self._root_cache.get(z)
        if feats is None or len(self.features) != self._root_cache_size:
            if len(self.features) != self._root_cache_size:  # new features may now exist
                self._root_cache, self._root_cache_size = {}, len(self.features)
            body = z.body if hasattr(z, "body") else z
            parts = body.args if isinstance(body, And) else (body,)
            chans = sorted(a.fn.name if is_attribute_atom(a) else "other" for a in parts)
            found = []
            for name in (f"lf\tconjuncts={min(len(parts), 3)}", f"lf\tchannels={'+'.join(chans)}"):
                j = self.features.get(name)
                if j is not None:
                    found.append(j)
            feats = self._root_cache[z] = tuple(found)
        w = self.features.values()
        return float(sum(w[j] for j in feats)), feats

    _lex_filter = None
    _candidates: dict = {}
    _root_cache: dict = {}      # logical form -> its root feature indices (per feature-set size)
    _root_cache_size = -1

    # ------------------------------------------------------------------ parsing
    def parse(self, sentence: str, beam: int | None = None) -> ParseResult:
        """The top logical forms of ``sentence``; never raises for unknown words or punctuation.

        An empty sentence (no words) or one whose every word is skipped gives a result with no
        logical forms and ``reason`` saying why. Past ``max_tokens`` words the rest are skipped
        unparsed (listed in ``skipped``), which bounds the time per sentence.
        """
        if not isinstance(sentence, str):
            raise GalError(f"a sentence must be a string, not {type(sentence).__name__}")
        beam = self.beam if beam is None else int(beam)
        if beam < 1:
            raise GalError(f"beam must be at least 1, got {beam}")
        tokens = tokenize(sentence)
        if not tokens:
            return ParseResult(self, sentence, [], [], reason="empty sentence: no words to parse")
        rest = tokens[self.max_tokens:]
        tokens = tokens[:self.max_tokens]
        roots = cky(tokens, self, self.span_beam or beam, max_words=max(self.lexicon.max_words, 1),
                    forms=beam)
        reason = None
        if rest:
            reason = f"sentence has {len(tokens) + len(rest)} words; words after {self.max_tokens} skipped"
        return ParseResult(self, sentence, tokens, roots, reason=reason, truncated=rest)

    # ------------------------------------------------------------------ learning and i/o
    def fit(self, pairs, passes: int = 10, lr: float | None = None, seed: int = 0) -> "Parser":
        """Supervised learning from (sentence, logical form) pairs; see :mod:`gal_ppl.ccg.learn`."""
        from gal_ppl.ccg.learn import fit_supervised

        fit_supervised(self, pairs, passes=passes, lr=self.lr if lr is None else lr, seed=seed)
        return self

    def save(self, directory) -> None:
        from gal_ppl.ccg.io import save_parser

        save_parser(self, directory)

    @classmethod
    def load(cls, directory) -> "Parser":
        from gal_ppl.ccg.io import load_parser

        return load_parser(directory)
