"""The words the parser reads a sentence as (lower-cased; punctuation dropped, inner hyphens and
apostrophes kept), shared by the parser (:mod:`gal_ppl.ccg.parser`) and its supervised
learning (:mod:`gal_ppl.ccg.learn`)."""

from __future__ import annotations

import re

__all__ = ["tokenize"]

_TOKEN = re.compile(r"[^\W_]+(?:['\-][^\W_]+)*", re.UNICODE)


def tokenize(sentence: str) -> list[str]:
    """Lower-cased words; punctuation dropped, inner hyphens and apostrophes kept (half-pipe)."""
    return [t.lower() for t in _TOKEN.findall(sentence)]
