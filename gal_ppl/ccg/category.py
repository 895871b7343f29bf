"""CCG categories and the combinators: forward/backward application and composition.

A category is atomic (``S``, ``N``, ``NP``, optionally with a feature, ``S[dcl]``) or complex,
``X/Y`` (wants a ``Y`` on its right) or ``X\\Y`` (on its left). The combinators act on
(category, logical form) pairs (Steedman 2000; Kwiatkowski et al. 2011, section 3):

    X/Y : f   Y : a      =>  X : f(a)           (>)
    Y : a     X\\Y : f    =>  X : f(a)           (<)
    X/Y : f   Y/Z : g    =>  X/Z : λv.f(g(v))   (>B)
    Y\\Z : g   X\\Y : f    =>  X\\Z : λv.f(g(v))   (<B)

Logical forms are returned in canonical form (:func:`gal_ppl.logic.canonical`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

from gal_ppl.logic import App, Expr, Lam, LogicError, Var, canonical, type_of
from gal_ppl.logic.types import cached_hash


@cached_hash
@dataclass(frozen=True, slots=True)
class Category:
    """Atomic when ``slash`` is None (``name``, ``feature``); else ``result slash arg``."""

    name: str | None = None
    feature: str | None = None
    slash: str | None = None
    result: Category | None = None
    arg: Category | None = None
    _h: int | None = field(default=None, compare=False, repr=False)

    @property
    def is_atomic(self) -> bool:
        return self.slash is None

    def __str__(self) -> str:
        if self.is_atomic:
            return self.name + (f"[{self.feature}]" if self.feature else "")
        r = str(self.result) if self.result.is_atomic else f"({self.result})"
        a = str(self.arg) if self.arg.is_atomic else f"({self.arg})"
        return f"{r}{self.slash}{a}"

    def __repr__(self) -> str:
        return f"Category({str(self)!r})"

    def __reduce__(self):  # a copy or an unpickled category is the shared one (intern_category)
        return _category, (self.name, self.feature, self.slash, self.result, self.arg)


def _category(name, feature, slash, result, arg) -> Category:
    return intern_category(Category(name=name, feature=feature, slash=slash, result=result, arg=arg))


_CATEGORIES: dict[Category, Category] = {}
_FORMS: dict[Expr, Expr] = {}


def _intern(table: dict, x, cap: int):
    """The object of ``table`` equal to ``x`` (``x`` itself the first time); the table is
    emptied past ``cap`` entries, which only costs identity hits, never correctness."""
    got = table.get(x)
    if got is None:
        if len(table) > cap:
            table.clear()
        got = table[x] = x
    return got


def intern_category(c: Category) -> Category:
    """The one shared object equal to ``c``: the chart's dictionaries keyed by category then
    compare by identity, not by walking two equal trees."""
    return _intern(_CATEGORIES, c, 100_000)


def intern_form(z: Expr | None) -> Expr | None:
    """The one shared object equal to ``z`` (among the combinators' results): derivations
    that reach the same form from different parts then share it, and the dictionaries keyed
    by form (the cut to the best forms, root features, ``ParseResult``) compare by identity."""
    return None if z is None else _intern(_FORMS, z, 400_000)


def atomic(name: str, feature: str | None = None) -> Category:
    return Category(name=name, feature=feature)


def parse_category(text: str) -> Category:
    """Parse ``N``, ``S[dcl]``, ``N/N``, ``(S\\NP)/N``; slashes associate to the left."""
    toks, i = [], 0
    while i < len(text):
        ch = text[i]
        if ch.isspace():
            i += 1
        elif ch in "/\\()":
            toks.append((ch, i))
            i += 1
        else:
            j = i
            while j < len(text) and (text[j].isalnum() or text[j] in "_[]"):
                j += 1
            if j == i:
                raise LogicError(f"unexpected {ch!r} in category", text, i)
            toks.append((text[i:j], i))
            i = j
    pos = 0

    def prim():
        nonlocal pos
        if pos >= len(toks):
            raise LogicError("category ends early", text, len(text))
        tok, at = toks[pos]
        pos += 1
        if tok == "(":
            c = expr()
            if pos >= len(toks) or toks[pos][0] != ")":
                raise LogicError("expected ')'", text, toks[pos][1] if pos < len(toks) else len(text))
            pos += 1
            return c
        if tok in "/\\)":
            raise LogicError(f"unexpected {tok!r}", text, at)
        if "[" in tok:
            name, feat = tok.split("[", 1)
            return atomic(name, feat.rstrip("]"))
        return atomic(tok)

    def expr():
        nonlocal pos
        c = prim()
        while pos < len(toks) and toks[pos][0] in "/\\":
            s = toks[pos][0]
            pos += 1
            c = Category(slash=s, result=c, arg=prim())
        return c

    c = expr()
    if pos != len(toks):
        raise LogicError(f"unexpected {toks[pos][0]!r}", text, toks[pos][1])
    return intern_category(c)


def matches(want: Category, have: Category) -> bool:
    """Whether ``have`` fills an argument slot ``want`` (an unset feature matches any)."""
    if want.is_atomic or have.is_atomic:
        if not (want.is_atomic and have.is_atomic and want.name == have.name):
            return False
        return want.feature is None or have.feature is None or want.feature == have.feature
    return want.slash == have.slash and matches(want.arg, have.arg) and matches(want.result, have.result)


@lru_cache(maxsize=200_000)
def apply_lf(f: Expr, a: Expr) -> Expr | None:
    """``canonical(f(a))``, or None if the types do not fit."""
    try:
        ft = type_of(f)
        if not ft.is_function or ft.arg != type_of(a):
            return None
        return intern_form(canonical(App(f, (a,))))
    except LogicError:
        return None


@lru_cache(maxsize=200_000)
def compose_lf(f: Expr, g: Expr) -> Expr | None:
    """``canonical(λv.f(g(v)))``, or None if the types do not fit."""
    try:
        ft, gt = type_of(f), type_of(g)
        if not (ft.is_function and gt.is_function and gt.ret == ft.arg):
            return None
        v = Var("v_", gt.arg)
        return intern_form(canonical(Lam(v, App(f, (App(g, (v,)),)))))
    except LogicError:
        return None


@lru_cache(maxsize=20_000)
def category_rules(lc: Category, rc: Category) -> tuple[tuple[str, Category, str, bool], ...]:
    """The combinators that apply to categories ``lc`` ``rc`` (adjacent, in that order).

    Each is ``(rule, result category, "apply" | "compose", left_is_functor)``; the logical
    forms decide afterwards whether the types fit. Cached: the chart asks once per pair of
    categories, not once per pair of items.
    """
    out = []
    if not lc.is_atomic and lc.slash == "/":
        if matches(lc.arg, rc):
            out.append((">", intern_category(lc.result), "apply", True))
        elif not rc.is_atomic and rc.slash == "/" and matches(lc.arg, rc.result):
            out.append((">B", intern_category(Category(slash="/", result=lc.result, arg=rc.arg)), "compose", True))
    if not rc.is_atomic and rc.slash == "\\":
        if matches(rc.arg, lc):
            out.append(("<", intern_category(rc.result), "apply", False))
        elif not lc.is_atomic and lc.slash == "\\" and matches(rc.arg, lc.result):
            out.append(("<B", intern_category(Category(slash="\\", result=rc.result, arg=lc.arg)), "compose", False))
    return tuple(out)


def combine_lfs(op: str, left_is_functor: bool, lf: Expr, rf: Expr) -> Expr | None:
    """The logical form of one combinator step (see :func:`category_rules`)."""
    f, a = (lf, rf) if left_is_functor else (rf, lf)
    return apply_lf(f, a) if op == "apply" else compose_lf(f, a)


def combine(left: tuple[Category, Expr], right: tuple[Category, Expr]):
    """Every ``(rule, category, logical form)`` the combinators give for two adjacent items."""
    (lc, lf), (rc, rf) = left, right
    out = []
    for rule, cat, op, left_fn in category_rules(lc, rc):
        z = combine_lfs(op, left_fn, lf, rf)
        if z is not None:
            out.append((rule, cat, z))
    return out
