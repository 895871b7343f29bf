"""The probabilistic CCG semantic parser (FUBL-style factored lexicon, beam CKY, log-linear).

See Kwiatkowski et al. (2011) and ``docs/parser.md`` (design and usage).
"""

from gal_ppl.ccg.category import Category, atomic, combine, parse_category
from gal_ppl.ccg.lexicon import FactoredLexicon, Lexeme, Template, induce_templates, make_template
from gal_ppl.ccg.model import FeatureIndex
from gal_ppl.ccg.parse_batch import ParseBatch
from gal_ppl.ccg.parser import Derivation, Parser, ParseResult
from gal_ppl.ccg.tokens import tokenize

__all__ = [
           "Category",
           "Derivation",
           "FactoredLexicon",
           "FeatureIndex",
           "Lexeme",
           "ParseBatch",
           "ParseResult",
           "Parser",
           "Template",
           "atomic",
           "combine",
           "induce_templates",
           "make_template",
           "parse_category",
           "tokenize",
]
