"""Compiled-chart plans shared between parsers of equal lexicon, by content.

A :class:`~gal_ppl.ccg.chart_core.PlanCache` belongs to one parser and keys its plans on that
parser's lexicon version, so a parser loaded again from the same model folder (each run of an
experiment starts from the supervised model on disk, and adds the same new-word lexemes)
makes every sentence's plan again. :data:`SHARED_PLANS` holds the plans of every parser of
the process by :func:`lexicon_signature`, everything of the parser a plan reads, by value: a
parser whose signature equals another's finds each sentence's plan made (a copy without the
last parse's result, which names its parser). The plans do not depend on the weights.
"""

from __future__ import annotations

from collections import OrderedDict
from itertools import count
from typing import Any

__all__ = ["SHARED_PLANS", "SharedPlans", "lexicon_signature", "own_copy"]


def lexicon_signature(parser: Any) -> tuple:
    """Everything of ``parser`` that a plan reads, by value: its class, the feature names
    (lexemes, templates, items, skipped words, root features: their indices), the constants'
    types, the lexicon's lexemes and templates in order, the lexeme and template feature
    indices, the items and which templates each lexeme fits, and ``dup_constant``'s index.
    Two parsers with equal signatures make equal plans of every sentence (the categories are
    interned and the forms coded by structure; the leaves' labels are frozen dataclasses,
    equal by value)."""
    lex = parser.lexicon_
    return (type(parser), tuple(parser.features_.names), tuple(sorted(parser.constant_types_.items())),
            tuple(lex.lexemes), tuple(lex.templates), bool(lex._plurals), tuple(parser._lex_feat),
            tuple(parser._tmpl_feat), tuple(parser._item_feat.items()),
            tuple((li, tuple(ts)) for li, ts in parser._fits.items()), parser.dup_index)


class SharedPlans:
    """Plans keyed by ``(tokens and max_words, codes generation, signature number)``, the
    signatures numbered by :meth:`number` (numbers never reused). Bounded: the plans of the
    ``max_signatures`` signatures last numbered or used are kept (a parser's stale states, as a
    supervised fit adds lexeme after lexeme, go first), at most ``max_entries`` of each."""

    def __init__(self, max_entries: int = 20_000, max_signatures: int = 4):
        self.max_entries, self.max_signatures = max_entries, max_signatures
        self.signatures: OrderedDict[tuple, int] = OrderedDict()
        self.plans: dict[int, dict[tuple, Any]] = {}   # signature number -> its plans
        self.stats = {"shared": 0, "signatures": 0}
        self._numbers = count(1)

    def number(self, signature: tuple) -> int:
        """The number of ``signature`` (a new one for a signature not seen), now the most
        recently used; the least recently used signature and its plans go past the bound."""
        k = self.signatures.get(signature)
        if k is None:
            k = self.signatures[signature] = next(self._numbers)
            self.plans[k] = {}
            self.stats["signatures"] += 1
            while len(self.signatures) > self.max_signatures:
                _, old = self.signatures.popitem(last=False)
                self.plans.pop(old, None)
        else:
            self.signatures.move_to_end(signature)
        return k

    def get(self, key: tuple, number: int):
        got = self.plans.get(number, {}).get(key)
        if got is not None:
            self.stats["shared"] += 1
        return got

    def put(self, key: tuple, number: int, plan: Any) -> None:
        plans = self.plans.get(number)
        if plans is None:   # its signature was dropped since it was numbered
            return
        if len(plans) >= self.max_entries:
            plans.clear()
        plans[key] = plan

    def clear(self) -> None:
        self.plans.clear()
        self.signatures.clear()


#: the process's shared plans (a forked worker starts with its parent's)
SHARED_PLANS = SharedPlans()


def own_copy(plan: Any) -> Any:
    """``plan`` for another parser: the same weight-free arrays and root features (shared:
    by value the same for both), without the last parse's result (which names its parser)."""
    out = object.__new__(type(plan))
    for name in type(plan).__slots__:
        setattr(out, name, getattr(plan, name))
    out.last = None
    return out
