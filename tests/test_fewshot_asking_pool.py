"""EPIG for "ask me" over a pool of scenes (gal_ppl.serve.asking_pool) against brute force: the
pairwise mutual information of the answers enumerated term by term, zero without uncertainty,
a disambiguating object preferred between two readings, and a session's pool question."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))

from serve_data import (  # noqa: E402, F401 (data, toys: shared fixtures)
    SENTENCE,
    data,
    toys,
)

from gal_ppl.errors import GalError  # noqa: E402
from gal_ppl.serve.asking_pool import best_question_in_pool, epig_bits  # noqa: E402

DT = torch.float64


def brute_epig(p, w):
    """Mean over t != o of I(A_o; A_t), the joint enumerated over the four answer pairs."""
    r, n = p.shape
    w = w / w.sum()
    out = []
    for o in range(n):
        total = 0.0
        for t in range(n):
            if t == o:
                continue
            mi = 0.0
            for a in (0, 1):
                for b in (0, 1):
                    joint = sum(float(w[k]) * (float(p[k, o]) if a else 1 - float(p[k, o]))
                                * (float(p[k, t]) if b else 1 - float(p[k, t])) for k in range(r))
                    pa = sum(float(w[k]) * (float(p[k, o]) if a else 1 - float(p[k, o])) for k in range(r))
                    pb = sum(float(w[k]) * (float(p[k, t]) if b else 1 - float(p[k, t])) for k in range(r))
                    if joint > 0:
                        mi += joint * math.log2(joint / (pa * pb))
            total += mi
        out.append(total / (n - 1))
    return out


def test_epig_matches_the_enumerated_mutual_information():
    g = torch.Generator().manual_seed(3)
    p = torch.rand(7, 5, generator=g, dtype=DT)
    p[0, 1], p[2, 3] = 0.0, 1.0                      # certain answers in some draws
    w = torch.rand(7, generator=g, dtype=DT)
    got = epig_bits(p, w)
    assert got.tolist() == pytest.approx(brute_epig(p, w), abs=1e-10)


def test_epig_is_zero_when_every_draw_agrees():
    p = torch.tensor([[0.2, 0.7, 0.5]], dtype=DT).repeat(4, 1)
    assert epig_bits(p, torch.ones(4, dtype=DT)).abs().max() < 1e-12
    assert epig_bits(torch.tensor([[0.3]], dtype=DT), torch.ones(1, dtype=DT)).tolist() == [0.0]


def test_epig_prefers_the_object_that_tells_blue_from_sphere():
    # two readings, equally likely; objects: blue sphere, blue cube, red sphere, red cube, and two
    # more blue cubes and red spheres as targets. Under "blue" the blue ones are yes; under
    # "sphere" the spheres. The blue sphere and the red cube agree under both: nothing to learn.
    blue = torch.tensor([1, 1, 0, 0, 1, 0], dtype=DT)
    sphere = torch.tensor([1, 0, 1, 0, 0, 1], dtype=DT)
    p = torch.stack([blue, sphere]) * 0.98 + 0.01
    gains = epig_bits(p, torch.tensor([0.5, 0.5], dtype=DT))
    assert gains[0] < 1e-3 and gains[3] < 1e-3
    assert min(gains[1], gains[2]) > 0.3


def test_epig_refuses_bad_input():
    with pytest.raises(GalError):
        epig_bits(torch.tensor([[1.5]], dtype=DT), torch.ones(1, dtype=DT))
    with pytest.raises(GalError):
        epig_bits(torch.zeros(2, 3, dtype=DT), torch.ones(3, dtype=DT))


def test_a_sessions_pool_question_is_an_unasked_object_of_the_pool(toys, data, tmp_path):  # noqa: F811 (fixtures)
    from gal_ppl.joint import JointModel
    from gal_ppl.serve import TeachingSession

    session = TeachingSession(JointModel.load(toys[1]), data.scenes, tmp_path)
    session.teach(SENTENCE, "s001", [o.id for o in data.scene("s001").objects
                                     if o.attributes.get("color") == "blue"])
    pool = ["s002", "s005"]
    problems = {sid: session._problem(SENTENCE, data.scene(sid)) for sid in pool}
    scenes = {sid: data.scene(sid) for sid in pool}
    first = best_question_in_pool(session.model, problems, scenes, samples=64)
    assert first is not None
    assert len(first["gains"]) == sum(len(data.scene(s).objects) for s in pool)
    assert all(g["gain_bits"] >= 0 and 0 <= g["p_yes"] <= 1 for g in first["gains"])
    assert first["gain_bits"] == max(g["gain_bits"] for g in first["gains"])
    again = best_question_in_pool(session.model, problems, scenes, samples=64,
                                  exclude={(first["scene"], first["object"])})
    assert (again["scene"], again["object"]) != (first["scene"], first["object"])
    # seeded: the same call gives the same gains
    same = best_question_in_pool(session.model, problems, scenes, samples=64)
    assert [g["gain_bits"] for g in same["gains"]] == [g["gain_bits"] for g in first["gains"]]


def test_installed_logits_and_the_answer_entropy_question(toys, data, tmp_path):  # noqa: F811 (fixtures)
    from gal_ppl.joint import JointModel, scene_features
    from gal_ppl.learning.fewshot import state_of
    from gal_ppl.learning.laplace import augment
    from gal_ppl.learning.logit_uncertainty import reading_logits
    from gal_ppl.learning.meanings import conjunctive_classifiers
    from gal_ppl.serve import TeachingSession
    from gal_ppl.serve.asking_pool import best_question_by_answer_entropy, installed_reading_logits

    session = TeachingSession(JointModel.load(toys[1]), data.scenes, tmp_path)
    session.teach(SENTENCE, "s001", [o.id for o in data.scene("s001").objects
                                     if o.attributes.get("color") == "blue"])
    model, st = session.model, state_of(session.model)
    scene = data.scene("s002")
    problem = session._problem(SENTENCE, scene)
    plain = reading_logits(model, scene, problem)
    mine = installed_reading_logits(model, scene, problem)
    top = int(torch.argmax(problem.log_prior))
    new = [c for c in conjunctive_classifiers(problem.logical_forms[top]) if c in st.posteriors]
    assert new, "the top reading after a lesson uses the refitted new classifier"
    for i, ((m0, v0), (m1, v1)) in enumerate(zip(plain, mine)):
        if i != top:
            assert torch.equal(m0, m1) and torch.equal(v0, v1)
    bank = model.bank
    for c in new:
        ch = bank.channel_of[c]
        x = (scene_features(scene, [ch])[ch].double() - bank.mean[ch].double()) / bank.std[ch].double()
        k = problem.classifiers.index(c)
        assert torch.allclose(mine[top][0][:, k], augment(x) @ st.posteriors[c].mean)
        assert (mine[top][1][:, k] >= 0).all()
    # the answer entropy, by hand from those means
    prior = problem.log_prior.double().exp()
    prior = prior / prior.sum()
    p_yes = sum(float(prior[i]) * torch.sigmoid(mine[i][0][:, [problem.classifiers.index(c) for c in
                                                               conjunctive_classifiers(z)]]).prod(1)
                for i, z in enumerate(problem.logical_forms))
    q = best_question_by_answer_entropy(model, {"s002": problem}, {"s002": scene})
    assert [g["p_yes"] for g in q["gains"]] == pytest.approx(p_yes.tolist(), abs=1e-9)
    for g in q["gains"]:
        p = g["p_yes"]
        h = 0.0 if p in (0.0, 1.0) else -(p * math.log2(p) + (1 - p) * math.log2(1 - p))
        assert g["gain_bits"] == pytest.approx(h, abs=1e-9)
    assert q["gain_bits"] == max(g["gain_bits"] for g in q["gains"])
    other = best_question_by_answer_entropy(model, {"s002": problem}, {"s002": scene},
                                            exclude={("s002", q["object"])})
    assert other["object"] != q["object"]
