"""The lexical rules the two notations of logical forms share between reading
(:mod:`gal_ppl.logic.syntax`) and writing (:func:`gal_ppl.logic.expr.to_paper`,
:func:`~gal_ppl.logic.expr.to_ascii`): keywords, operator symbols, which characters make a
name, and the type a constant gets when none is written.
"""

from __future__ import annotations

from gal_ppl.logic.types import C, T, Type, predicate_type

__all__ = ["KEYWORDS", "SYMBOLS", "default_const_type"]

KEYWORDS = {"lambda": "lam", "exists": "exists", "and": "and", "or": "or", "not": "not",
            "true": "true", "false": "false"}
SYMBOLS = {"λ": "lam", "\\": "lam", "∃": "exists", "∧": "and", "&": "and", "∨": "or", "|": "or",
           "¬": "not", "!": "not", "~": "not", "(": "(", ")": ")", ".": ".", ",": ","}
_NAME_EXTRA = set("_#-'")
PAPER_ONLY_CHARS = set("λ∃∧∨¬.,&|!~\\")  # characters only the paper notation uses


def is_name_char(ch: str, first: bool) -> bool:
    if ch in SYMBOLS or ch in "$:" or ch.isspace():
        return False
    return ch.isalnum() or ch in ("_#" if first else _NAME_EXTRA)


def default_const_type(context: str, arg_types: tuple[Type, ...] = ()) -> Type:
    """Inferred type of a constant: in function position ('fn'), boolean operand ('bool'), else c."""
    if context == "fn":
        return predicate_type(arg_types)
    return T if context == "bool" else C
