"""Misspelt words read as the known word one edit away (the parser's ``spelling`` option).

A word the parser has never seen (in no supervised sentence and in no lexeme: not in
:meth:`~gal_ppl.ccg.parser_lexicon.ParserLexicon.vocabulary`) is otherwise skipped. With ``spelling`` on, such
a word of at least :data:`MIN_LENGTH` letters is read as the word of the vocabulary within one
edit of it (a letter left out, added, changed, or two neighbours swapped: the optimal string
alignment distance of Damerau 1964, who found one such edit behind about 80% of misspellings)
when there is exactly one; none or several (ambiguous) leave it as it is (skipped). Shorter
words have too many neighbours one edit away ("bar", "bat", "bag") to guess.

Only words unknown to the whole vocabulary change, so a word that training gave its own
lexemes is never rewritten: the option matters at prediction time, for words that no training
sentence had. It is off by default (the parser's behaviour before it), and is never built from
test data: the vocabulary is what the parser learnt.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Sequence

__all__ = ["MIN_LENGTH", "correct", "normalise", "spelt", "within_one_edit"]

#: the shortest word the normaliser rewrites
MIN_LENGTH = 4


def within_one_edit(a: str, b: str) -> bool:
    """Whether ``a`` and ``b`` differ by at most one deletion, insertion, substitution or swap of
    two neighbouring letters (optimal string alignment distance <= 1)."""
    if a == b:
        return True
    la, lb = len(a), len(b)
    if abs(la - lb) > 1:
        return False
    if la == lb:
        diff = [i for i in range(la) if a[i] != b[i]]
        if len(diff) == 1:
            return True
        return len(diff) == 2 and diff[1] == diff[0] + 1 and a[diff[0]] == b[diff[1]] and a[diff[1]] == b[diff[0]]
    if la > lb:
        a, b = b, a   # a is the shorter: b is a with one letter added
    i = 0
    while i < len(a) and a[i] == b[i]:
        i += 1
    return a[i:] == b[i + 1:]


def correct(word: str, vocabulary: Collection[str], min_length: int = MIN_LENGTH) -> str:
    """``word`` itself when it is in ``vocabulary``, shorter than ``min_length``, or has no
    single word of ``vocabulary`` within one edit; else that word."""
    if word in vocabulary or len(word) < min_length:
        return word
    near = [v for v in vocabulary if abs(len(v) - len(word)) <= 1 and within_one_edit(word, v)]
    return near[0] if len(near) == 1 else word


def normalise(tokens: Sequence[str], vocabulary: Collection[str], min_length: int = MIN_LENGTH) -> list[str]:
    """:func:`correct` applied to each token."""
    return [correct(t, vocabulary, min_length) for t in tokens]


def spelt(tokens: Sequence[str], vocabulary: Collection[str], readable: Callable[[str], bool]) -> list[str]:
    """``tokens`` as a parser with its ``spelling`` on reads them: each word it cannot read (not
    in ``vocabulary``, the parser's :meth:`~gal_ppl.ccg.parser_lexicon.ParserLexicon.vocabulary`, and not
    ``readable``, having no lexical entry: an unknown plural of a known singular is read by the
    lexicon) goes through :func:`correct` against the vocabulary."""
    return [t if t in vocabulary or readable(t) else correct(t, vocabulary) for t in tokens]
