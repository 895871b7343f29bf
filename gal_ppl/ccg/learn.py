"""Supervised learning of the parser from (sentence, logical form) pairs.

Lexical induction is *template-based lexical generation* (GENLEX, Zettlemoyer and Collins
2005) on FUBL's factored lexicon, not FUBL's split-merge: our logical forms are conjunctions
of attribute atoms, for which higher-order unification finds exactly the splits that
:func:`gal_ppl.ccg.lexicon.induce_templates` lists, so templates are induced once from the
gold forms and only lexemes remain to be found. For an example, every n-gram of the sentence
is paired with every constant of the gold form as a scratch lexeme, scored by
``init_scale · (P(c | g) − 1/2)`` with ``P(c | g) = n(g, c) / (n(g) + 1)`` counted over the
training set (FUBL too starts lexeme weights from co-occurrence); the best-scoring
derivation of the gold form, not letting two items share a constant, decides which scratch
lexemes join the lexicon. Induction runs for an example whenever the gold form is not the
model's top parse.

Relational and negated gold forms (``λx.a(x) ∧ ∃y.R(x,y) ∧ b(y)``, ``λx.a(x) ∧ ¬b(x)``):
a relation constant (declared on channel ``relation``) is paired with every n-gram of up to
:data:`MAX_RELATION_WORDS` words ("to the right of"), other constants with n-grams of up to
``parser.max_ngram`` words, and a negation with n-grams of up to ``max_ngram`` words as a
lexeme without constants, scored by the co-occurrence of the n-gram with negated gold forms
(only the sentence's best-scoring n-grams are proposed: "not", not "that").
A gold form that names one constant twice ("the orange one left of the orange ball") lets two
items share it during its induction.

Then one step of online gradient ascent on ``log P(z_gold | x)`` with latent derivations
(the gold form's derivations against all the beam's, eq. 1 of Kwiatkowski et al. 2011),
taken by autograd through :meth:`ParseResult.log_probs`, with the rate
``learning_rate / (1 + decay·t)``, ``t`` counting updates; ``passes`` passes over a seeded
shuffle. The step is the update ``torch.optim.SGD(maximize=True)`` with a ``LambdaLR``
schedule makes, written out (``sgd_ascent_step``: the same arithmetic, a test checks the
weights against the optimiser's bit for bit): the optimiser's per-step machinery (profiler
records, hooks, the scheduler) cost more than the step itself, ~0.1 ms an update of a
supervised start's thousands. A beam of one form (the gold) is no step at all: ``log P(z_gold |
x) = 0`` for every ``θ`` (the form's log-sum minus itself), so autograd's gradient is exactly
zero and the step leaves every weight as it is; such an update is counted (``t`` and
``fit_stats_["updates"]``) without building the graph (``ONE_FORM_SHORTCUT``; 73% of
``gal demo``'s supervised updates).
"""

from __future__ import annotations

from collections import Counter
from typing import TYPE_CHECKING

import numpy as np
import torch

from gal_ppl.ccg.lexicon import RELATION, Lexeme, induce_templates, is_relation_atom
from gal_ppl.ccg.model import root_feature_names
from gal_ppl.ccg.tokens import tokenize
from gal_ppl.errors import DataError
from gal_ppl.logic import App, Expr, LogicError, Not, atom_key, canonical, fn, is_attribute_atom, parse_lf
from gal_ppl.logic.types import E, T

if TYPE_CHECKING:   # annotations only: the parser calls this module (Parser.fit)
    from gal_ppl.ccg.parser import Parser

#: the most words of a relation's n-gram in lexical induction ("on the right of").
MAX_RELATION_WORDS = 4
#: the co-occurrence name of a negation (a lexeme without constants).
NEGATION = "¬"
#: count an update whose beam holds the gold form alone without its (exactly zero) gradient;
#: False computes that gradient and steps along it (the tests' oracle: the same weights bit for bit)
ONE_FORM_SHORTCUT = True


def gold_constants(z: Expr) -> tuple[frozenset[str], frozenset[str], bool, bool]:
    """``(attribute constants, relation constants, negated?, some attribute constant twice?)``."""
    attrs: list[str] = []
    rels, neg = set(), False
    for n in z.walk():
        if is_relation_atom(n):
            rels.add(n.fn.name)
        elif isinstance(n, App) and is_attribute_atom(n):
            attrs.append(atom_key(n)[0])
        elif isinstance(n, Not):
            neg = True
    return frozenset(attrs), frozenset(rels), neg, len(attrs) != len(set(attrs))


def _cooccurring(tokens: list[str], z: Expr, max_ngram: int) -> set[tuple[tuple[str, ...], str]]:
    """The (n-gram, constant) pairs GENLEX may propose for gold form ``z``."""
    attrs, rels, neg, _ = gold_constants(z)
    out = {(g, c) for g in _ngrams(tokens, max_ngram) for c in attrs}
    if neg:
        out |= {(g, NEGATION) for g in _ngrams(tokens, max_ngram)}
    if rels:
        out |= {(g, r) for g in _ngrams(tokens, max(max_ngram, MAX_RELATION_WORDS)) for r in rels}
    return out


def _ngrams(tokens: list[str], n: int) -> set[tuple[str, ...]]:
    return {tuple(tokens[i:i + k]) for k in range(1, n + 1) for i in range(len(tokens) - k + 1)}


def prepare(pairs) -> list[tuple[str, list[str], Expr]]:
    """Validated ``(sentence, tokens, canonical gold)``; DataError naming the pair otherwise."""
    out = []
    for i, pair in enumerate(pairs):
        try:
            sentence, lf = pair
        except (TypeError, ValueError):
            raise DataError("expected a (sentence, logical form) pair", field=f"pairs[{i}]") from None
        try:
            z = canonical(parse_lf(lf) if isinstance(lf, str) else lf)
        except LogicError as e:
            raise DataError(f"bad logical form: {e}", field=f"pairs[{i}]") from None
        if z.type != fn(E, T):
            raise DataError(f"logical form {z} has type {z.type}, not <e,t>", field=f"pairs[{i}]")
        tokens = tokenize(sentence)
        if not tokens:
            raise DataError("empty sentence", field=f"pairs[{i}]")
        out.append((sentence, tokens, z))
    return out


def fit_supervised(parser: Parser, pairs, passes: int = 10, learning_rate: float = 0.1, seed: int = 0,
                   lr: float | None = None) -> Parser:
    """Learn ``parser``'s lexicon and weights from ``pairs`` in place (see the module docstring);
    ``lr`` is the old name of ``learning_rate``."""
    if lr is not None:
        learning_rate = lr
    data = prepare(pairs)
    # constants and their channels, templates, vocabulary, root-feature vocabulary (the
    # templates of a gold form once: a training set repeats its few forms many times)
    templates: dict[Expr, list] = {}
    for _, tokens, z in data:
        for n in z.walk():
            if is_relation_atom(n):
                parser.add_constant(n.fn.name, RELATION)
            elif isinstance(n, App) and is_attribute_atom(n):
                for a in n.args[1:]:
                    parser.add_constant(a.name, n.fn.name)
        if z not in templates:
            templates[z] = induce_templates(z, parser.max_slots)
        for t in templates[z]:
            parser.add_template(t)
        for w in tokens:
            parser.features.add(f"skipw\t{w}")
        for name in root_feature_names(z):  # the names the parser fires at the root
            parser.features.add(name)
    # co-occurrence of n-grams and constants
    n_g: Counter = Counter()
    n_gc: Counter = Counter()
    longest = max(parser.max_ngram, MAX_RELATION_WORDS) if any(gold_constants(z)[1] for _, _, z in data) \
        else parser.max_ngram
    for _, tokens, z in data:
        for g in _ngrams(tokens, longest):
            n_g[g] += 1
        for g, c in _cooccurring(tokens, z, parser.max_ngram):
            n_gc[(g, c)] += 1

    def init(g, c):
        return parser.init_scale * (n_gc[(g, c)] / (n_g[g] + 1.0) - 0.5)

    rng = np.random.default_rng(seed)
    t = 0
    stats = Counter()
    for _ in range(passes):
        for idx in rng.permutation(len(data)):
            _, tokens, gold = data[idx]
            sentence = " ".join(tokens)
            result = parser.parse(sentence)
            forms = result.logical_forms
            if not forms or forms[0] != gold:
                stats["induction"] += _induce(parser, tokens, gold, init)
                result = parser.parse(sentence)
                forms = result.logical_forms
            if gold not in forms:
                stats["gold_not_in_beam"] += 1
                continue
            if len(forms) == 1 and ONE_FORM_SHORTCUT:   # the gold alone: log P = 0 for every θ
                t += 1
                stats["updates"] += 1
                continue
            w = parser.weights   # induction may have grown it (a new leaf tensor): SGD keeps no state
            (grad,) = torch.autograd.grad(result.log_probs()[forms.index(gold)], w)
            sgd_ascent_step(w, grad, learning_rate, parser.decay, t)
            t += 1
            stats["updates"] += 1
    parser.fit_stats_ = dict(stats, examples=len(data), passes=passes)
    return parser


def sgd_ascent_step(weights: torch.Tensor, grad: torch.Tensor, learning_rate: float, decay: float, t: int) -> None:
    """One step of gradient *ascent* on ``weights`` along ``grad`` at the rate
    ``learning_rate / (1 + decay·t)``: what ``torch.optim.SGD([weights], lr=learning_rate,
    maximize=True)`` under ``LambdaLR(opt, lambda k: 1 / (1 + decay·k))`` does at its ``t``-th
    step (no momentum, no weight decay: ``w ← w − lr·(−g)``, the same floating-point result as
    ``w + lr·g``; the rate computed as the scheduler does, ``base · factor``)."""
    lr = learning_rate * (1.0 / (1.0 + decay * t))
    with torch.no_grad():
        weights.add_(grad, alpha=lr)


def _induce(parser: Parser, tokens: list[str], gold: Expr, init) -> int:
    """Add the scratch lexemes of the best gold derivation; returns how many were added."""
    attrs, rels, _, repeated = gold_constants(gold)
    consts = attrs | rels
    cands: dict[tuple[str, ...], list] = {}
    pairs = sorted(_cooccurring(tokens, gold, parser.max_ngram))
    # a negation is no constant the chart can keep apart, so only the n-grams that co-occur
    # most with negated forms ("not", not "that") may carry it
    best_neg = max((init(g, c) for g, c in pairs if c == NEGATION), default=None)
    for g, c in pairs:
        if c == NEGATION and init(g, c) < best_neg - 1e-12:
            continue
        lex = Lexeme(g, () if c == NEGATION else (c,))
        if parser.lexicon.lexeme_id(lex) is None:
            cands.setdefault(g, []).append((lex, init(g, c)))
    longest = max(parser.max_ngram, MAX_RELATION_WORDS) if rels else parser.max_ngram
    roots = parser.chart(tokens, parser.induction_beam, temporary=cands,
                         keep=lambda lex: set(lex.constants) <= consts, allow_duplicates=repeated,
                         max_words=max(longest, parser.lexicon.max_words))
    best = next((r for r in roots if r.lf == gold), None)
    if best is None:
        return 0
    added = 0
    for leaf in best.leaves():
        if leaf.label and leaf.label[0] == "lex":
            lex = leaf.label[1]
            if parser.lexicon.lexeme_id(lex) is None:
                c = lex.constants[0] if lex.constants else NEGATION
                parser.add_lexeme(lex.words, lex.constants, weight=init(lex.words, c))
                added += 1
    return added
