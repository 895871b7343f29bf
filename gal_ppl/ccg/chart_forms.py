"""The compiled chart's logical forms: :mod:`gal_ppl.logic` forms coded as ids of the C
extension's form store (held by ``_chart_core.Core``) and read back.

The store hash-conses forms by structure (equal forms are one id, as the Python chart's
dictionaries compare forms by ``==``) and makes the combinator steps itself: ``Core.step`` is
``gal_ppl.ccg.category.apply_lf`` / ``compose_lf`` (the
canonical form of ``f(a)`` or ``λv.f(g(v))``) over ids, without a Python call. Where the
Python code does what the C side does not write (renaming a binder a substitution would
capture, bound variables nested deeper than the base names ``x y z u v w`` / ``f g h k``, one
of those names among the form's constants or free variables, a form without a normal form
within the step budget) it answers ``-2`` and the chart asks Python
(``gal_ppl.ccg.chart_core._Codes.step``). ``tests/test_ccg_terms.py`` checks the C steps
against the Python ones on random forms.

:class:`CodedForms` codes a Python form (:meth:`CodedForms.code`, by the object's identity:
the object is held) and reads an id back as a Python form on first use (``forms[k]``, the
object :func:`~gal_ppl.ccg.category.intern_form` keeps, so derivations share it): the forms
the chart makes and no Python code looks at (most of a chart's inner spans) are never made in
Python.
"""

from __future__ import annotations

from gal_ppl.ccg.category import intern_form
from gal_ppl.logic import And, App, Const, Exists, Expr, Lam, Not, Or, Var
from gal_ppl.logic.types import BASE, Type

__all__ = ["KINDS", "CodedForms"]

#: the C store's kinds of node, by code
KINDS = (Var, Const, Lam, Exists, App, And, Or, Not)
_KIND = {k: i for i, k in enumerate(KINDS)}
_VAR, _CONST, _LAM, _EXISTS, _APP, _AND, _OR, _NOT = range(8)


class CodedForms:
    """The forms of the form store of one C core ``store`` (a ``_chart_core.Core``):
    ``forms[k]`` is form ``k`` as a Python form, :meth:`code` the id of a Python form;
    ``len(forms)`` the forms the store holds."""

    def __init__(self, store):
        self.terms = store
        self._objs: list[Expr | None] = []         # id -> the Python form read or coded
        self._ids: dict[int, tuple[Expr, int]] = {}  # id(form) -> (form, its id): by identity
        self._types: list[Type | None] = []
        self._type_ids: dict[Type, int] = {}

    def __len__(self) -> int:
        return self.terms.size()

    def __getitem__(self, k: int) -> Expr:
        objs = self._objs
        z = objs[k] if k < len(objs) else None
        if z is None:
            z = intern_form(self._read(k, {}))
            if k >= len(objs):
                objs.extend([None] * (k + 1 - len(objs)))
            objs[k] = z
            self._ids[id(z)] = (z, k)
        return z

    def many(self, ids: list[int]) -> list[Expr]:
        """``[self[k] for k in ids]``, the forms read before found without a call each."""
        objs, n = self._objs, len(self._objs)
        out = [objs[k] if k < n else None for k in ids]
        for i, z in enumerate(out):
            if z is None:
                out[i] = self[ids[i]]
        return out

    def _read(self, k: int, memo: dict[int, Expr]) -> Expr:
        z = memo.get(k)
        if z is not None:
            return z
        if k < len(self._objs) and self._objs[k] is not None:
            return self._objs[k]  # type: ignore[return-value]
        kind, a, b, args = self.terms.info(k)
        if kind in (_VAR, _CONST):
            z = KINDS[kind](a, self._type(b))
        elif kind in (_LAM, _EXISTS):
            z = KINDS[kind](self._read(a, memo), self._read(b, memo))
        elif kind == _APP:
            z = App(self._read(a, memo), tuple(self._read(x, memo) for x in args))
        elif kind == _NOT:
            z = Not(self._read(a, memo))
        else:
            z = KINDS[kind](tuple(self._read(x, memo) for x in args))
        memo[k] = z
        return z

    def _type(self, t: int) -> Type:
        types = self._types
        got = types[t] if t < len(types) else None
        if got is None:
            name, arg, ret = self.terms.type_info(t)
            got = BASE.get(name, Type(name)) if name is not None else Type(arg=self._type(arg), ret=self._type(ret))
            if t >= len(types):
                types.extend([None] * (t + 1 - len(types)))
            types[t] = got
        return got

    def type_id(self, t: Type) -> int:
        """The store's id of type ``t``."""
        got = self._type_ids.get(t)
        if got is None:
            got = self.terms.type(t.name) if t.name is not None else self.terms.type(
                None, self.type_id(t.arg), self.type_id(t.ret))  # type: ignore[arg-type]
            self._type_ids[t] = got
        return got

    def code(self, z: Expr) -> int:
        """The id of form ``z`` (coded on first sight of the object)."""
        got = self._ids.get(id(z))
        if got is not None and got[0] is z:
            return got[1]
        t = type(z)
        kind = _KIND.get(t)
        if kind is None:
            raise TypeError(f"not a logical form: {z!r}")
        if kind == _VAR:
            k = self.terms.term(_VAR, z.name, self.type_id(z.vtype))  # type: ignore[attr-defined]
        elif kind == _CONST:
            k = self.terms.term(_CONST, z.name, self.type_id(z.ctype))  # type: ignore[attr-defined]
        elif kind in (_LAM, _EXISTS):
            k = self.terms.term(kind, self.code(z.var), self.code(z.body))  # type: ignore[attr-defined]
        elif kind == _APP:
            k = self.terms.term(_APP, self.code(z.fn), -1,  # type: ignore[attr-defined]
                                tuple(self.code(a) for a in z.args))  # type: ignore[attr-defined]
        elif kind == _NOT:
            k = self.terms.term(_NOT, self.code(z.arg))  # type: ignore[attr-defined]
        else:
            k = self.terms.term(kind, 0, -1, tuple(self.code(a) for a in z.args))  # type: ignore[attr-defined]
        self._ids[id(z)] = (z, k)
        objs = self._objs
        if k >= len(objs):
            objs.extend([None] * (k + 1 - len(objs)))
        if objs[k] is None:
            objs[k] = z
        return k
