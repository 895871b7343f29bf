"""Logical forms: a typed lambda calculus for the paper's meaning representations.

Parse and print (:func:`parse_lf`, ``str(z)``, ``z.to_ascii()``), beta reduction and the
canonical form (:func:`canonical`), the execution model ``z(w)`` (:func:`evaluate`), the
propositional view of unary forms (:func:`unary_formula`) and object selection as CNF
(:func:`selection_cnf`); the built-ins ``neq`` (``x ≠ y``) and ``count`` (``|{y : φ(y)}| = n``)
of :mod:`gal_ppl.logic.builtins`. See Matuszek et al. (ICML 2012) section 3.

Example::

    >>> z = parse_lf("λx.color(x,red) ∧ shape(x,cube)")
    >>> z.to_ascii()
    '(lambda $x (and (color $x red) (shape $x cube)))'
    >>> sorted(classifiers_of(z))
    ['cube', 'red']
"""

from gal_ppl.logic.builtins import (
                                   BUILTIN_PREDICATES,
                                   COUNT,
                                   NEQ,
                                   count,
                                   count_parts,
                                   is_builtin,
                                   is_count,
                                   is_neq,
                                   neq,
                                   numeral,
)
from gal_ppl.logic.cnf import CNF, selection_cnf
from gal_ppl.logic.evaluate import atom_key, classifiers_of, evaluate, holds, is_attribute_atom, relations_of
from gal_ppl.logic.expr import (
                                FALSE,
                                TRUE,
                                And,
                                App,
                                Const,
                                Exists,
                                Expr,
                                Lam,
                                Not,
                                Or,
                                Var,
                                atom,
                                conj,
                                constants,
                                disj,
                                free_vars,
                                type_of,
)
from gal_ppl.logic.printing import to_ascii, to_paper
from gal_ppl.logic.propositional import Prop, unary_formula
from gal_ppl.logic.reduce import beta_normal, beta_step, canonical, is_normal, substitute
from gal_ppl.logic.syntax import parse_lf
from gal_ppl.logic.types import C, E, LogicError, NotFactorizable, T, Type, fn, parse_type

__all__ = [
    "parse_lf", "to_paper", "to_ascii", "LogicError", "NotFactorizable",
    "Expr", "Var", "Const", "Lam", "App", "And", "Or", "Not", "Exists", "TRUE", "FALSE",
    "atom", "conj", "disj", "constants", "free_vars", "type_of",
    "Type", "E", "T", "C", "fn", "parse_type",
    "beta_step", "beta_normal", "is_normal", "substitute", "canonical",
    "evaluate", "holds", "classifiers_of", "relations_of", "atom_key", "is_attribute_atom",
    "Prop", "unary_formula", "CNF", "selection_cnf",
    "NEQ", "COUNT", "BUILTIN_PREDICATES", "neq", "count", "is_neq", "is_count", "is_builtin",
    "count_parts", "numeral",
]
