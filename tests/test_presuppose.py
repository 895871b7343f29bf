"""The existence presupposition at prediction time (inference/presuppose.py): the best
non-empty set, checked against every world (the ``enum`` strategy and a hand product) on small
scenes, and the hill climb past ``EXHAUSTIVE`` objects on a factorising form, whose best
non-empty set is known in closed form."""

from __future__ import annotations

import itertools
import math

import pytest
import torch
from oracles import brute_force  # every (z, w) summed: the shared oracle

from gal_ppl.grounding import GroundingProblem
from gal_ppl.inference import get_strategy
from gal_ppl.inference.presuppose import EXHAUSTIVE, predict_nonempty
from gal_ppl.logic import parse_lf


def _logit(p):
    return math.log(p / (1 - p))


def _problem(forms, probs, left=None, prior=None):
    m = len(probs)
    ids = [f"o{i}" for i in range(m)]
    lg = torch.tensor([[_logit(p) for p in row] for row in probs], dtype=torch.float64)
    kw = {}
    if left is not None:
        kw = {"relations": ["left_of"], "relation_logits": torch.tensor(
            [[[_logit(left(a, b))] for b in range(m)] for a in range(m)], dtype=torch.float64)}
    lp = torch.log(torch.tensor(prior or [1.0 / len(forms)] * len(forms), dtype=torch.float64))
    return GroundingProblem([parse_lf(z) for z in forms], lp, ["cube", "red"], lg, ids, **kw)


def test_a_factorising_form_whose_argmax_is_empty_gets_its_likeliest_object():
    p = [0.3, 0.45, 0.1, 0.2]
    prob = _problem(["λx.shape(x,cube)"], [[q, 0.5] for q in p])
    exact = get_strategy("exact")
    assert exact.predict(prob).selected == []
    pred = predict_nonempty(exact, prob)
    # by hand: P(G) = prod_{o in G} p_o prod_{o not in G} (1 - p_o) over the non-empty sets
    best = max((s for k in range(1, 5) for s in itertools.combinations(range(4), k)),
               key=lambda s: math.prod(p[o] if o in s else 1 - p[o] for o in range(4)))
    assert pred.selected == [f"o{o}" for o in best] == ["o1"]
    assert pred.log_prob == pytest.approx(math.log(math.prod(p[o] if o == 1 else 1 - p[o] for o in range(4))))
    assert pred.diagnostics["presupposition"]["empty_log_prob"] == pytest.approx(
        math.log(math.prod(1 - q for q in p)))
    assert "presupposition" in pred.method


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_a_coupled_beam_matches_every_world(seed):
    """A superlative and a relational reading in one beam, unsure classifiers: the best
    non-empty set of ``exact`` is the one every world's sum (the shared oracle) scores best."""
    g = torch.Generator().manual_seed(seed)
    m = 3
    probs = (torch.rand(m, 2, generator=g, dtype=torch.float64) * 0.6).tolist()
    lefts = torch.rand(m, m, generator=g, dtype=torch.float64).tolist()
    prob = _problem(["λx.shape(x,cube) ∧ ¬∃y.shape(y,cube) ∧ left_of(y,x)",
                     "λx.color(x,red) ∧ ∃y.left_of(x,y) ∧ shape(y,cube)"],
                    probs, left=lambda a, b: min(max(lefts[a][b], 0.02), 0.98), prior=[0.7, 0.3])
    exact = get_strategy("exact")
    pred = predict_nonempty(exact, prob)
    sets = brute_force(prob)[3]
    best = max((s for s in sets if s), key=lambda s: sets[s])
    assert set(pred.selected) == set(best)
    assert pred.log_prob == pytest.approx(math.log(sets[best]), abs=1e-9)
    plain = exact.predict(prob)
    if plain.selected:                       # nothing to presuppose: the same answer
        assert pred.selected == plain.selected
    else:
        assert max(sets, key=lambda s: sets[s]) == frozenset()


def test_past_the_exhaustive_size_the_climb_finds_the_likeliest_object():
    m = EXHAUSTIVE + 3
    p = [0.05 + 0.4 * ((7 * i) % m) / m for i in range(m)]
    prob = _problem(["λx.shape(x,cube)"], [[q, 0.5] for q in p])
    pred = predict_nonempty(get_strategy("exact"), prob)
    assert pred.selected == [f"o{max(range(m), key=lambda o: p[o])}"]
    assert "local optimum" in pred.method


def test_a_non_empty_argmax_is_kept():
    prob = _problem(["λx.shape(x,cube)"], [[0.9, 0.5], [0.2, 0.5], [0.7, 0.5]])
    exact = get_strategy("exact")
    first = exact.predict(prob)
    assert predict_nonempty(exact, prob, pred=first) is first and first.selected == ["o0", "o2"]


def test_a_strategy_whose_sets_cannot_be_scored_gets_the_object_of_the_largest_marginal():
    """MC-SAT's sets are not scored one by one (slow, and its importance sampler may never
    reproduce a set): the object of the largest marginal, log_prob not computed."""
    from gal_ppl.inference.base import InferenceError

    class Unscored(type(get_strategy("exact"))):
        def selection_log_probs(self, problem, masks):
            raise InferenceError("not reproduced")

    p = [0.3, 0.45, 0.1]
    prob = _problem(["λx.shape(x,cube)"], [[q, 0.5] for q in p])
    pred = predict_nonempty(Unscored(), prob)
    assert pred.selected == ["o1"] and math.isnan(pred.log_prob) and "largest marginal" in pred.method


def test_a_sampled_empty_argmax_takes_the_best_non_empty_set_of_its_own_estimate():
    """MC-SAT's argmax is ∅ but its estimate puts most of the rest on a set of two objects (a
    reading that almost never selects, beside one that selects o0 and o1): the presupposed
    answer is that pair, as the exact strategy's, with the sampler's log estimate, not the one
    object of the largest marginal (which can never be a two-object target). Where no sampled
    world selects anything the one-object fallback stays."""
    prob = _problem(["λx.color(x,red)", "λx.shape(x,cube)"],
                    [[0.95, 0.01], [0.95, 0.01], [0.01, 0.01]], prior=[0.6, 0.4])
    exact = get_strategy("exact")
    assert exact.predict(prob).selected == []
    want = predict_nonempty(exact, prob)
    assert want.selected == ["o0", "o1"]
    mcsat = get_strategy("mcsat", seed=0)
    plain = mcsat.predict(prob)
    assert plain.selected == [] and plain.diagnostics["best_nonempty"]["mask"] == [True, True, False]
    got = predict_nonempty(mcsat, prob, pred=plain)
    assert got.selected == want.selected and "sampled estimate" in got.method
    assert math.exp(got.log_prob) == pytest.approx(want.prob, abs=0.05)
    assert got.z.shape == want.z.shape and float(got.z.sum()) == pytest.approx(1.0)
    none = type(plain)(selected=[], mask=plain.mask, log_prob=0.0, z=plain.z,
                       marginals=torch.tensor([0.0, 0.2, 0.1], dtype=torch.float64), method="samples",
                       diagnostics={"strategy": "mcsat", "best_nonempty": None})
    old = predict_nonempty(mcsat, prob, pred=none)
    assert old.selected == ["o1"] and math.isnan(old.log_prob) and "largest marginal" in old.method


def test_the_select_path_presupposes_only_when_asked():
    """``predict_selection`` (the step of ``JointModel.select``): the plain argmax without
    ``presuppose``, the best non-empty set with it, and a clear error for a strategy that cannot."""
    from gal_ppl.grounding.selection import predict_selection

    p = [0.3, 0.45, 0.1, 0.2]
    prob = _problem(["λx.shape(x,cube)"], [[q, 0.5] for q in p])
    exact = get_strategy("exact")
    assert predict_selection(exact, prob).selected == []
    assert predict_selection(exact, prob, presuppose=True).selected == predict_nonempty(exact, prob).selected == ["o1"]
    full = _problem(["λx.shape(x,cube)"], [[0.9, 0.5], [0.2, 0.5]])
    assert predict_selection(exact, full, presuppose=True).selected == ["o0"]

    class Bare:                       # predict only: fine until the presupposition is needed
        def predict(self, problem):
            return exact.predict(problem)

    assert predict_selection(Bare(), full, presuppose=True).selected == ["o0"]
    with pytest.raises(TypeError, match="predict_nonempty"):
        predict_selection(Bare(), prob, presuppose=True)


def test_evaluation_counts_a_refused_inference_and_goes_on(tmp_path):
    """``evaluate_model(..., refused=(UnsupportedProblem,))``: a refused statement selects
    nothing and is marked, the others are scored as before; without ``refused`` it stops."""
    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.data.io import load_dataset
    from gal_ppl.evaluation import evaluate_model
    from gal_ppl.experiments.splits import INITIAL, paper_split
    from gal_ppl.inference.base import UnsupportedProblem
    from gal_ppl.perception import featurize_dataset
    from gal_ppl.synth.benchmark import generate_benchmark

    torch.set_num_threads(1)
    ds = featurize_dataset(load_dataset(generate_benchmark(tmp_path / "toys", scenes=6, seed=0, progress=False)),
                           extractor="fast", progress=False)
    split = paper_split(ds, seed=0)
    torch.manual_seed(0)
    model = bootstrap(ds, INITIAL, examples=split.init, seed=0)
    exs = list(split.init)[:6]
    exact = get_strategy("exact")
    bad = {exs[1].sentence, exs[4].sentence}

    class Picky(type(exact)):
        def predict(self, problem, **kw):
            if problem.info["sentence"] in bad:
                raise UnsupportedProblem("not this one")
            return super().predict(problem, **kw)

    _, plain = evaluate_model(model, ds, exact, exs)
    scores, rows = evaluate_model(model, ds, Picky(), exs, refused=(UnsupportedProblem,))
    assert [("refused" in r) for r in rows] == [e.sentence in bad for e in exs]
    for r, q in zip(rows, plain, strict=True):
        assert r["selected"] == ([] if "refused" in r else q["selected"])
    assert scores.examples == len(exs)
    with pytest.raises(UnsupportedProblem):
        evaluate_model(model, ds, Picky(), exs)
