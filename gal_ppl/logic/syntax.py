"""Reading logical forms in two notations (:func:`gal_ppl.logic.expr.to_paper` and
:func:`~gal_ppl.logic.expr.to_ascii` write them; the lexical rules both share are
:mod:`gal_ppl.logic.notation`).

Paper notation (Matuszek et al. 2012, Figure 2)::

    λx.color(x,red) ∧ shape(x,cube)        also: lambda x. color(x,red) & shape(x,cube)
    λf.λx.f(x) ∧ color(x,#0)               ∃y.left(x,y)   ¬color(x,red) ∨ shape(x,arch)

ASCII (Cornell SPF style)::

    (lambda $x (and (color $x red) (shape $x cube)))

Operators: ``λ``/``lambda``/``\\``; ``∧``/``&``/``and``; ``∨``/``|``/``or``; ``¬``/``!``/``~``/
``not``; ``∃``/``exists``; ``true``, ``false``. Binders extend as far right as possible, ``¬``
binds tightest, then ``∧``, then ``∨``. In paper notation a name bound by an enclosing binder
is a variable and any other name a constant; ``$x`` marks a (possibly free) variable in both.

Types are inferred: a variable applied to n arguments is ``<e,..,<e,t>>``, other variables
``e``; a constant applied to arguments is a predicate from their types to ``t``, a constant in
an operand of and/or/not is ``t``, any other constant ``c``. Write ``name:type`` (e.g.
``λf:<e,t>.``, ``o1:e``) to override; printing writes the annotation only where it differs from
the inferred type, so print-then-parse is the identity (for expressions without one-operand
and/or, which the parser never builds).
"""

from __future__ import annotations

from gal_ppl.logic.expr import And, App, Const, Exists, Expr, Lam, Not, Or, Var, type_of
from gal_ppl.logic.notation import KEYWORDS, PAPER_ONLY_CHARS, SYMBOLS, default_const_type, is_name_char
from gal_ppl.logic.types import E, LogicError, T, Type, parse_type, predicate_type


def tokenize(text: str) -> list[tuple[str, str, int]]:
    """Tokens ``(kind, value, column)``; the last is ``("end", "", len(text))``."""
    out, i, n = [], 0, len(text)
    while i < n:
        ch = text[i]
        if ch.isspace():
            i += 1
            continue
        if (ch == "&" and text.startswith("&&", i)) or (ch == "|" and text.startswith("||", i)):
            out.append((SYMBOLS[ch], ch * 2, i))
            i += 2
            continue
        if ch in SYMBOLS:
            out.append((SYMBOLS[ch], ch, i))
            i += 1
            continue
        if ch == ":":
            j = i + 1
            while j < n and text[j].isspace():
                j += 1
            start, depth = j, 0
            if j < n and text[j] == "<":
                while j < n:
                    depth += text[j] == "<"
                    depth -= text[j] == ">"
                    j += 1
                    if depth == 0:
                        break
            else:
                while j < n and (text[j].isalnum() or text[j] == "_"):
                    j += 1
            if start == j:
                raise LogicError("expected a type after ':'", text, start)
            try:
                t = parse_type(text[start:j])
            except LogicError as e:
                raise LogicError(e.reason, text, start + (e.position or 0)) from None
            out.append(("type", t, i))
            i = j
            continue
        sigil = ch == "$"
        j = i + 1 if sigil else i
        if j >= n or not is_name_char(text[j], True):
            raise LogicError(f"unexpected character {text[j] if j < n else 'end'!r}", text, j)
        k = j + 1
        while k < n and is_name_char(text[k], False):
            k += 1
        word = text[j:k]
        if sigil:
            out.append(("var", word, i))
        elif word in KEYWORDS:
            out.append((KEYWORDS[word], word, i))
        else:
            out.append(("name", word, i))
        i = k
    out.append(("end", "", n))
    return out


# --------------------------------------------------------------------------- raw trees
# ("bind", kind, name, type|None, body, pos) ("op", kind, [args], pos) ("not", arg, pos)
# ("ref", name, type|None, explicit_var, pos) ("app", fn, [args], pos) ("lit", bool, pos)

class _Reader:
    def __init__(self, text: str):
        self.text = text
        self.toks = tokenize(text)
        self.i = 0

    def peek(self, k: int = 0):
        return self.toks[min(self.i + k, len(self.toks) - 1)]

    def take(self, kind: str | None = None, what: str | None = None):
        tok = self.peek()
        if kind is not None and tok[0] != kind:
            shown = "end of input" if tok[0] == "end" else repr(tok[1])
            raise LogicError(f"expected {what or kind!r}, found {shown}", self.text, tok[2])
        self.i += 1
        return tok

    def opt_type(self):
        return self.take()[1] if self.peek()[0] == "type" else None

    def fail_here(self, what: str):
        tok = self.peek()
        shown = "end of input" if tok[0] == "end" else repr(tok[1])
        raise LogicError(f"expected {what}, found {shown}", self.text, tok[2])

    # paper notation --------------------------------------------------------------
    def p_expr(self):
        if self.peek()[0] in ("lam", "exists"):
            return self.p_binder()
        return self.p_chain("or")

    def p_binder(self):
        kind, _, pos = self.take()
        tok = self.peek()
        if tok[0] not in ("name", "var"):
            self.fail_here("a variable name")
        self.i += 1
        vtype = self.opt_type()
        self.take(".", "'.'")
        return ("bind", kind, tok[1], vtype, self.p_expr(), pos)

    def p_chain(self, op: str):
        """``a op b op ...`` as ``("op", op, [a, b, ...], pos)``, one operand as itself: an ``or``
        chain's operands are ``and`` chains, an ``and`` chain's unary forms (``and`` binds tighter)."""
        pos = self.peek()[2]
        args = []
        while True:
            args.append(self.p_chain("and") if op == "or" else self.p_unary())
            if self.peek()[0] != op:
                return args[0] if len(args) == 1 else ("op", op, args, pos)
            self.i += 1

    def p_unary(self):
        kind, _, pos = self.peek()
        if kind == "not":
            self.i += 1
            return ("not", self.p_unary(), pos)
        if kind in ("lam", "exists"):
            return self.p_binder()
        return self.p_postfix()

    def p_postfix(self):
        node = self.p_primary()
        while self.peek()[0] == "(":
            pos = self.take()[2]
            args = [self.p_expr()]
            while self.peek()[0] == ",":
                self.i += 1
                args.append(self.p_expr())
            self.take(")", "')' or ','")
            node = ("app", node, args, pos)
        return node

    def p_primary(self):
        if self.peek()[0] == "(":
            self.i += 1
            node = self.p_expr()
            self.take(")", "')'")
            return node
        return self.leaf() or self.fail_here("a logical form")

    def leaf(self):
        """The name (with its optional type) or truth constant at the cursor, read, as a raw
        ``ref``/``lit`` node; None, reading nothing, at any other token. Both notations."""
        kind, value, pos = self.peek()
        if kind in ("name", "var"):
            self.i += 1
            return ("ref", value, self.opt_type(), kind == "var", pos)
        if kind in ("true", "false"):
            self.i += 1
            return ("lit", kind == "true", pos)
        return None

    # ASCII s-expressions -----------------------------------------------------------
    def a_expr(self):
        node = self.leaf()
        if node is not None:
            return node
        pos = self.peek()[2]
        if self.peek()[0] != "(":
            self.fail_here("'(' or a name")
        self.i += 1
        head, hv, hpos = self.peek()
        if head in ("lam", "exists"):
            self.i += 1
            tok = self.take("var", "a $variable")
            vtype = self.opt_type()
            body = self.a_expr()
            self.take(")", "')'")
            return ("bind", head, tok[1], vtype, body, pos)
        if head in ("and", "or", "not"):
            self.i += 1
            args = []
            while self.peek()[0] not in (")", "end"):
                args.append(self.a_expr())
            self.take(")", "')'")
            if head == "not":
                if len(args) != 1:
                    raise LogicError("not takes exactly one operand", self.text, hpos)
                return ("not", args[0], pos)
            if len(args) == 1:
                return args[0]
            return ("op", head, args, pos)
        fn = self.a_expr()
        args = []
        while self.peek()[0] not in (")", "end"):
            args.append(self.a_expr())
        self.take(")", "')'")
        if not args:
            raise LogicError("application without arguments", self.text, pos)
        return ("app", fn, args, pos)


def _usage_type(name: str, raw, explicit_only: bool) -> Type:
    """Type of variable ``name`` from how the raw tree applies it (free occurrences)."""
    def find(node):
        tag = node[0]
        if tag == "bind":
            return None if node[2] == name else find(node[4])
        if tag == "op":
            for a in node[2]:
                r = find(a)
                if r is not None:
                    return r
            return None
        if tag == "not":
            return find(node[1])
        if tag == "app":
            f = node[1]
            if f[0] == "ref" and f[1] == name and (f[3] or not explicit_only) and f[2] is None:
                return predicate_type((E,) * len(node[2]))
            for a in [f] + list(node[2]):
                r = find(a)
                if r is not None:
                    return r
        return None

    return find(raw) or E


def _build(raw, scope: dict[str, Var], text: str, paper: bool, free: dict[str, Var],
           context: str = "other", arg_types: tuple[Type, ...] = ()) -> Expr:
    tag = raw[0]
    if tag == "bind":
        _, kind, name, vtype, body, pos = raw
        var = Var(name, vtype or _usage_type(name, body, explicit_only=not paper))
        inner = dict(scope)
        inner[name] = var
        b = _build(body, inner, text, paper, free, "bool" if kind == "exists" else "other")
        if kind == "exists" and _checked_type(b, text, raw[5]) != T:
            raise LogicError("the body of ∃ must be a formula (type t)", text, pos)
        return Lam(var, b) if kind == "lam" else Exists(var, b)
    if tag == "op":
        args = tuple(_build(a, scope, text, paper, free, "bool") for a in raw[2])
        out = And(args) if raw[1] == "and" else Or(args)
        _checked_type(out, text, raw[3])
        return out
    if tag == "not":
        out = Not(_build(raw[1], scope, text, paper, free, "bool"))
        _checked_type(out, text, raw[2])
        return out
    if tag == "lit":
        return And(()) if raw[1] else Or(())
    if tag == "app":
        args = tuple(_build(a, scope, text, paper, free) for a in raw[2])
        types = tuple(_checked_type(a, text, raw[3]) for a in args)
        fn = _build(raw[1], scope, text, paper, free, "fn", types)
        out = App(fn, args)
        _checked_type(out, text, raw[3])
        return out
    _, name, annot, explicit, pos = raw
    if explicit or (paper and name in scope):
        if name in scope and (annot is None or annot == scope[name].vtype):
            return scope[name]
        if name in scope:
            raise LogicError(f"variable {name} annotated {annot} but bound as {scope[name].vtype}",
                             text, pos)
        if name not in free:
            free[name] = Var(name, annot or (predicate_type(arg_types) if context == "fn" else E))
        return free[name]
    return Const(name, annot or default_const_type(context, arg_types))


def _checked_type(e: Expr, text: str, pos: int) -> Type:
    try:
        return type_of(e)
    except LogicError as err:
        raise LogicError(f"ill-typed: {err.reason}", text, pos) from None


def parse_lf(text: str, notation: str = "auto") -> Expr:
    """Parse a logical form in paper notation or ASCII (``notation='auto'`` looks at the text).

    Raises :class:`LogicError` naming the column (with a caret) of the first problem.
    """
    if not isinstance(text, str):
        raise LogicError(f"a logical form must be a string, not {type(text).__name__}")
    if notation == "auto":
        stripped = text.lstrip()
        # ASCII never uses the paper's binder dot, commas or operator symbols
        notation = "ascii" if stripped.startswith("(") and not any(ch in text for ch in PAPER_ONLY_CHARS) \
            else "paper"
    reader = _Reader(text)
    if reader.peek()[0] == "end":
        raise LogicError("empty logical form", text, 0)
    raw = reader.a_expr() if notation == "ascii" else reader.p_expr()
    if reader.peek()[0] != "end":
        tok = reader.peek()
        raise LogicError(f"unexpected {tok[1]!r} after a complete logical form", text, tok[2])
    return _build(raw, {}, text, notation != "ascii", {})
