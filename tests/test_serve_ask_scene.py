""""Ask me" proposing a scene through the request layer (POST /api/ask with ``pool``): the pool
is the shown scene and seeded other scenes, the question is the best of the whole pool (the
scoring functions called directly are the oracle), objects a lesson already answered are not
asked about, so a taught scene makes the model propose another; the answer is a lesson on the
proposed scene that undo takes back; bad ``pool``/``score`` values are clean 400s."""

from __future__ import annotations

import sys
import typing
from pathlib import Path

import pytest
import torch

pytest.importorskip("starlette")
pytest.importorskip("httpx2")

sys.path.insert(0, str(Path(__file__).resolve().parent))

from serve_data import LESSONS, SENTENCE, data, purple, session, toys  # noqa: E402, F401 (fixtures)

from gal_ppl.serve import create_app  # noqa: E402
from gal_ppl.serve import schemas as S  # noqa: E402
from gal_ppl.serve.asking_pool import best_question_by_answer_entropy, best_question_in_pool  # noqa: E402
from gal_ppl.serve.lessons import introduce_words, snapshot  # noqa: E402
from gal_ppl.serve.session import ASK_SCORES  # noqa: E402


@pytest.fixture
def client(session, tmp_path):  # noqa: F811 (fixtures)
    from starlette.testclient import TestClient

    app = create_app(session, upload_dir=tmp_path / "uploads")
    return TestClient(app, raise_server_exceptions=False, base_url="http://127.0.0.1:8000")


def ask(client, **body):
    r = client.post("/api/ask", json={"sentence": SENTENCE, **body})
    assert r.status_code == 200, r.text
    return r.json()


def weights(model):
    return [model.parser.weights.detach().clone()] + [p.detach().clone() for p in model.bank.parameters()]


def test_ask_proposes_the_best_question_of_a_seeded_pool_of_scenes(client, session, data):  # noqa: F811
    sid = LESSONS[0]
    w0 = weights(session.model)
    q = ask(client, scene=sid, pool=3)
    assert q["pool"][0] == sid and len(set(q["pool"])) == 4 and set(q["pool"]) <= set(data.scenes)
    assert q == ask(client, scene=sid, pool=3)                      # seeded: the same pool, the same question
    assert q["score"] == "entropy" and q["proposed_scene"] == (q["scene"] != sid)
    assert q["object"] in data.scene(q["scene"]).object_ids
    # the oracle: the scoring function over the same pool, on the model the first lesson would make
    model = snapshot(session.model)
    introduce_words(model, SENTENCE, seed=session.seed)
    from gal_ppl.learning.teaching import start_new_classifiers

    start_new_classifiers(model)
    scenes = {s: data.scene(s) for s in q["pool"]}
    problems = {s: session._problem(SENTENCE, sc, model=model) for s, sc in scenes.items()}
    ref = best_question_by_answer_entropy(model, problems, scenes)
    assert (q["scene"], q["object"]) == (ref["scene"], ref["object"])
    assert len(q["gains"]) == sum(len(sc.object_ids) for sc in scenes.values())
    assert q["gain_bits"] == pytest.approx(max(g["gain_bits"] for g in q["gains"]))
    epig = ask(client, scene=sid, pool=3, score="epig")
    ref = best_question_in_pool(model, problems, scenes, seed=session.seed)
    assert epig["score"] == "epig" and (epig["scene"], epig["object"]) == (ref["scene"], ref["object"])
    assert ask(client, scene=sid)["pool"] == [sid]                 # no pool: the shown scene only
    assert all(torch.equal(a, b) for a, b in zip(weights(session.model), w0))   # asking changes nothing


def test_a_taught_scene_makes_the_model_propose_another_and_undo_takes_the_answer_back(client, session, data):  # noqa: F811
    sid = LESSONS[0]
    r = client.post("/api/teach", json={"sentence": SENTENCE, "scene": sid, "objects": purple(data.scene(sid))})
    assert r.status_code == 200, r.text
    r = client.post("/api/ask", json={"sentence": SENTENCE, "scene": sid})
    assert r.status_code == 400 and "already" in r.json()["error"]   # every answer of the scene is known
    q = ask(client, scene=sid, pool=len(data.scenes) - 1)
    assert q["proposed_scene"] and q["scene"] != sid and q["question"].startswith(f"In scene {q['scene']}: ")
    w1 = weights(session.model)
    yes = q["object"] in purple(data.scene(q["scene"]))
    r = client.post("/api/answer", json={"sentence": SENTENCE, "scene": q["scene"], "object": q["object"],
                                         "answer": yes}).json()
    assert r["lesson"]["scene"] == q["scene"] and r["lesson"]["known"] == [q["object"]]
    again = ask(client, scene=sid, pool=len(data.scenes) - 1)
    assert (again["scene"], again["object"]) != (q["scene"], q["object"])   # answered: not asked again
    assert client.post("/api/undo", json={}).json()["lessons"] == 1
    assert all(torch.equal(a, b) for a, b in zip(weights(session.model), w1))


@pytest.mark.parametrize(("body", "fragment"), [
    ({"pool": 17}, "field 'pool'"), ({"pool": "4"}, "field 'pool'"), ({"pool": -1}, "field 'pool'"),
    ({"pool": True}, "field 'pool'"), ({"score": "bald"}, "field 'score'"),
])
def test_bad_pool_or_score_is_a_clean_400(client, body, fragment):
    r = client.post("/api/ask", json={"sentence": SENTENCE, "scene": LESSONS[0], **body})
    assert r.status_code == 400 and fragment in r.json()["error"] and "Traceback" not in r.text


def test_the_schema_takes_the_sessions_scores():
    assert typing.get_args(S.AskRequest.model_fields["score"].annotation) == ASK_SCORES
