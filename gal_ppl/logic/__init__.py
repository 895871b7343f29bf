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

from gal_ppl.logic.atoms import atom_key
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
from gal_ppl.logic.evaluate import classifiers_of, evaluate, holds, is_attribute_atom, relations_of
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
                                   to_ascii,
                                   to_paper,
                                   type_of,
)
from gal_ppl.logic.propositional import Prop, unary_formula
from gal_ppl.logic.reduce import beta_normal, beta_step, canonical, is_normal, substitute
from gal_ppl.logic.syntax import parse_lf
from gal_ppl.logic.types import C, E, LogicError, NotFactorizable, T, Type, fn, parse_type

__all__ = [
                                   "BUILTIN_PREDICATES",
                                   "CNF",
                                   "COUNT",
                                   "FALSE",
                                   "NEQ",
                                   "TRUE",
                                   "And",
                                   "App",
                                   "C",
                                   "Const",
                                   "E",
                                   "Exists",
                                   "Expr",
                                   "Lam",
                                   "LogicError",
                                   "Not",
                                   "NotFactorizable",
                                   "Or",
                                   "Prop",
                                   "T",
                                   "Type",
                                   "Var",
                                   "atom",
                                   "atom_key",
                                   "beta_normal",
                                   "beta_step",
                                   "canonical",
                                   "classifiers_of",
                                   "conj",
                                   "constants",
                                   "count",
                                   "count_parts",
                                   "disj",
                                   "evaluate",
                                   "fn",
                                   "free_vars",
                                   "holds",
                                   "is_attribute_atom",
                                   "is_builtin",
                                   "is_count",
                                   "is_neq",
                                   "is_normal",
                                   "neq",
                                   "numeral",
                                   "parse_lf",
                                   "parse_type",
                                   "relations_of",
                                   "selection_cnf",
                                   "substitute",
                                   "to_ascii",
                                   "to_paper",
                                   "type_of",
                                   "unary_formula",
]
