"""The parser's lexicon side: what GENLEX and online EM add to a :class:`~gal_ppl.ccg.parser.Parser`.

Constants, templates and lexemes added to FUBL's factored lexicon (:mod:`gal_ppl.ccg.lexicon`),
the feature each addition makes (a lexeme's, a template's, and one per lexeme-template pair
that fits), the weight-free lexical entries of an n-gram, and :attr:`ParserLexicon.version`,
the counter every such change bumps (caches outside the parser key on it).
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING

from gal_ppl.ccg.lexicon import RELATION, FactoredLexicon, Lexeme, Template, relation_templates
from gal_ppl.errors import GalError

if TYPE_CHECKING:
    from gal_ppl.ccg.model import FeatureIndex

__all__ = ["ParserLexicon"]


class ParserLexicon:
    """The lexicon edits of :class:`~gal_ppl.ccg.parser.Parser` (a mixin: the parser's
    constructor makes the state these methods keep, ``lexicon_``, ``features_``,
    ``constant_types_`` and the feature indices of lexemes, templates and items)."""

    lexicon_: FactoredLexicon
    features_: FeatureIndex
    constant_types_: dict[str, str]
    _version: int
    _version_size: int
    _lex_feat: list[int]
    _tmpl_feat: list[int]
    _item_feat: dict[tuple[int, int], int]
    _fits: dict[int, list[int]]
    _entries: dict[tuple[str, ...], list]
    _entries_version: int

    @property
    def version(self) -> int:
        """A counter bumped on every change of the lexicon (constant, template, lexeme, item),
        of the feature index (replaced) and of the weight vector's shape (a feature added): two
        reads give the same number only when none of these changed between them. Caches of what
        the parser makes from its lexicon (plans, a lexeme M-step's indices) key on it."""
        n = len(self.features_)
        if n != self._version_size:  # a feature added since the last read (FeatureIndex.add)
            self._version, self._version_size = self._version + 1, n
        return self._version

    def add_constant(self, name: str, kind: str) -> None:
        """Declare constant ``name`` (e.g. ``NEW0``) of channel ``kind`` (``color``/``shape``)."""
        old = self.constant_types_.get(name)
        if old is not None and old != kind:
            raise GalError(f"constant {name!r} is already of type {old!r}, not {kind!r}")
        self.constant_types_[name] = kind
        self._version += 1
        for li, lex in enumerate(self.lexicon_.lexemes):  # lexemes waiting for this constant
            if name in lex.constants:
                self._connect_lexeme(li)

    def add_template(self, t: Template) -> int:
        ti, new = self.lexicon_.add_template(t)
        if new:
            self._version += 1
            self._tmpl_feat.append(self.features_.add(f"tmpl\t{t.key}"))
            for li in range(len(self.lexicon_.lexemes)):
                self._connect(li, ti)
        return ti

    def add_lexeme(self, words: tuple[str, ...], constants: tuple[str, ...], weight: float = 0.0) -> int:
        """Add a lexeme usable in every template that fits it; returns its feature index."""
        words = tuple(w.lower() for w in words)
        if not words or any(not w for w in words):
            raise GalError(f"a lexeme needs one or more non-empty words, got {words!r}")
        unknown = [c for c in constants if c not in self.constant_types_]
        if unknown:
            raise GalError(f"unknown constants {unknown}: declare them with add_constant(name, kind)")
        if any(self.constant_types_[c] == RELATION for c in constants):
            for t in relation_templates():  # a relation word (NEWk of online EM too) is a relation phrase
                self.add_template(t)
        li, new = self.lexicon_.add_lexeme(Lexeme(words, tuple(constants)))
        if new:
            self._version += 1
            self._lex_feat.append(self.features_.add(f"lex\t{' '.join(words)}\t{' '.join(constants)}", weight))
            self._connect_lexeme(li)
        return self._lex_feat[li]

    def _connect_lexeme(self, li: int):
        for ti in range(len(self.lexicon_.templates)):
            self._connect(li, ti)

    def _connect(self, li: int, ti: int):
        lex, t = self.lexicon_.lexemes[li], self.lexicon_.templates[ti]
        if (li, ti) in self._item_feat or not self.lexicon_.fits(lex, t, self.constant_types_):
            return
        self._version += 1
        self._item_feat[(li, ti)] = self.features_.add(f"item\t{li}\t{ti}")
        self._fits.setdefault(li, []).append(ti)

    def known_words(self) -> set[str]:
        """Words some lexeme of the lexicon contains."""
        return {w for lex in self.lexicon_.lexemes for w in lex.words}

    def vocabulary(self) -> set[str]:
        """Words of the supervised training sentences (lexeme or not: a word the supervised
        data taught the parser to skip is known to mean nothing) plus :meth:`known_words`."""
        seen = {name.split("\t", 1)[1] for name in self.features_.names if name.startswith("skipw\t")}
        return seen | self.known_words()

    def lexeme_weights(self) -> dict[tuple[tuple[str, ...], tuple[str, ...]], float]:
        w = self.features_.values()
        return {(l.words, l.constants): float(w[f]) for l, f in zip(self.lexicon_.lexemes, self._lex_feat)}

    def lexeme_feature_indices(self, words: Iterable[str]) -> list[int]:
        """The feature indices (into ``weights``) of every lexeme containing one of ``words``
        and of its lexeme-template items: the weights that say what those words mean."""
        words = set(words)
        taught = {li for li, lx in enumerate(self.lexicon_.lexemes) if set(lx.words) & words}
        idx = {self._lex_feat[li] for li in taught}
        idx |= {f for (li, _), f in self._item_feat.items() if li in taught}
        return sorted(idx)


    def lexical_entries(self, words: tuple[str, ...]) -> list[tuple]:
        """The weight-free part of :meth:`~gal_ppl.ccg.parser.Parser.lexical_items`:
        ``(category, lf, (lexeme, template, item) feature indices, label)`` for every lexeme of
        ``words`` in every template it fits (empty: no lexical entry), kept per lexicon version."""
        if self._entries_version != self._version:
            self._entries, self._entries_version = {}, self._version
        out = self._entries.get(words)
        if out is None:
            out = []
            for li in self.lexicon_.lexemes_for(words):
                lex = self.lexicon_.lexemes[li]
                for ti in self._fits.get(li, ()):
                    t = self.lexicon_.templates[ti]
                    f = (self._lex_feat[li], self._tmpl_feat[ti], self._item_feat[(li, ti)])
                    out.append((t.category, self.lexicon_.item_lf(li, ti), f, ("lex", lex, t)))
            self._entries[words] = out
        return out
