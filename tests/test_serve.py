"""gal serve at the API level (Starlette's TestClient), on a tiny rendered toys benchmark.

Teaching must change the model the way a lesson should, undo must restore it exactly, and
every bad request (malformed JSON, unknown scene or object, path tricks, oversized or invalid
uploads) must get a clear JSON message and never a traceback. "Ask me"'s expected information
gain is checked against a brute-force sum over possible worlds.
"""

from __future__ import annotations

import itertools
import math
import threading

import pytest
import torch

pytest.importorskip("starlette")
pytest.importorskip("httpx2")

from serve_data import (  # noqa: E402, F401 (data, session, toys: shared fixtures)
    LESSONS,
    SENTENCE,
    UNSEEN,
    data,
    purple,
    session,
    toys,
)

from gal_ppl.serve import create_app  # noqa: E402
from gal_ppl.serve.asking import best_question, entropy_bits, information_gains  # noqa: E402


@pytest.fixture
def client(session, tmp_path):
    from starlette.testclient import TestClient

    app = create_app(session, max_upload_bytes=8 * 1024 * 1024, upload_dir=tmp_path / "uploads")
    c = TestClient(app, raise_server_exceptions=False, base_url="http://127.0.0.1:8000")
    c.headers["X-Gal-Token"] = c.get("/api/state").json()["upload_token"]  # as the page does
    return c


def weights(model) -> list[torch.Tensor]:
    return [model.parser.weights.detach().clone()] + [p.detach().clone() for p in model.bank.parameters()]


def assert_clean_error(r, status, fragment):
    assert r.status_code == status, (r.status_code, r.text)
    body = r.json()
    assert fragment in body["error"], body
    assert "Traceback" not in r.text


# ---------------------------------------------------------------------------- looking and teaching

def test_state_scene_pictures_and_look(client, data):
    s = client.get("/api/state").json()
    assert [x["id"] for x in s["scenes"]] == sorted(data.scenes)
    info = client.get("/api/scene/s003").json()
    assert [o["id"] for o in info["objects"]] == data.scene("s003").object_ids
    png = client.get("/api/scene/s003/image.png?highlight=s2")
    assert png.status_code == 200 and png.content[:8] == b"\x89PNG\r\n\x1a\n"
    # the label map says which object each click point hits
    import io

    from PIL import Image

    lab = __import__("numpy").asarray(Image.open(io.BytesIO(client.get("/api/scene/s003/labels.png").content)))
    for j, o in enumerate(info["objects"]):
        x, y = o["point"]
        assert lab[y, x, 0] == j + 1, o
    r = client.post("/api/look", json={"sentence": "these are the yellow objects", "scene": "s003"}).json()
    assert r["beam"] and abs(sum(b["p_z_given_x"] for b in r["beam"]) - 1) < 1e-6
    assert r["selected"] == [o.id for o in data.scene("s003").objects if o.attributes.get("color") == "yellow"]
    assert set(r["classifiers"]["s0"]) >= {"yellow", "purple"}
    assert "yellow" in r["derivation"]


def test_teach_three_lessons_then_the_unseen_scene_undo_and_save(client, session, data, tmp_path):
    from gal_ppl.joint import JointModel

    w0 = weights(session.model)
    before = client.post("/api/look", json={"sentence": SENTENCE, "scene": UNSEEN}).json()
    for k, sid in enumerate(LESSONS, 1):
        r = client.post("/api/teach", json={"sentence": SENTENCE, "scene": sid,
                                            "objects": purple(data.scene(sid))})
        assert r.status_code == 200, r.text
        r = r.json()
        assert r["lessons"] == k and r["after"]["selected"] == purple(data.scene(sid))
    first = session.lessons()[0]
    assert first["new_words"] == ["glorp"] and len(first["new_classifiers"]) == 2
    best = r["lexemes_after"]["glorp"][0]
    assert best["constants"] == ["purple"], r["lexemes_after"]["glorp"][:3]
    after = client.post("/api/look", json={"sentence": SENTENCE, "scene": UNSEEN}).json()
    assert after["selected"] == purple(data.scene(UNSEEN)) != before["selected"]
    # save: a model folder inside the models folder that loads and selects the same
    saved = client.post("/api/save", json={"name": "taught"}).json()
    assert saved["path"] == str((tmp_path / "models" / "taught").resolve())
    m = JointModel.load(saved["path"])
    from gal_ppl.inference import get_strategy

    assert m.select(SENTENCE, data.scene(UNSEEN), get_strategy("exact")).selected == after["selected"]
    # undo three times: exactly the weights it started with
    for k in (2, 1, 0):
        assert client.post("/api/undo", json={}).json()["lessons"] == k
    assert "glorp" not in session.model.parser.known_words()
    for a, b in zip(weights(session.model), w0):
        assert torch.equal(a, b)
    assert_clean_error(client.post("/api/undo", json={}), 400, "nothing to undo")


def test_reset_and_answer_teach_about_one_object_only(client, session, data):
    w0 = weights(session.model)
    sid = LESSONS[0]
    q = client.post("/api/ask", json={"sentence": SENTENCE, "scene": sid}).json()
    assert q["object"] in data.scene(sid).object_ids and q["gain_bits"] >= 0
    yes = q["object"] in purple(data.scene(sid))
    r = client.post("/api/answer", json={"sentence": SENTENCE, "scene": sid, "object": q["object"],
                                         "answer": yes}).json()
    assert r["lesson"]["known"] == [q["object"]] and r["lesson"]["objects"] == ([q["object"]] if yes else [])
    assert client.post("/api/reset", json={}).json() == {"lessons": 0, "taught_words": []}
    for a, b in zip(weights(session.model), w0):
        assert torch.equal(a, b)


def test_concurrent_lessons_are_serialised(session, data):
    """Four lessons from four threads give the weights of the same four lessons one after
    another, in the order the session recorded (without the lock they would interleave)."""
    from gal_ppl.serve.lessons import teach

    jobs = [(sid, purple(data.scene(sid))) for sid in LESSONS + ["s001"]]
    pristine = __import__("copy").deepcopy(session.model)
    threads = [threading.Thread(target=session.teach, args=(SENTENCE, sid, objs)) for sid, objs in jobs]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    order = session.lessons()
    assert sorted(lesson["scene"] for lesson in order) == sorted(sid for sid, _ in jobs)
    for k, lesson in enumerate(order):
        teach(pristine, data.scene(lesson["scene"]), SENTENCE, lesson["objects"], seed=k,
              passes=session.lesson_passes, learning_rate=session.learning_rate)
    for a, b in zip(weights(session.model), weights(pristine)):
        assert torch.allclose(a, b, atol=1e-12)


def test_compare_runs_the_strategies_against_exact(client, data):
    r = client.post("/api/compare", json={"sentence": "these are the yellow objects", "scene": "s003",
                                          "specs": ["exact", "enum", "mcsat:num_samples=50,chains=4"],
                                          "samples": [10, 40]})
    assert r.status_code == 200, r.text
    r = r.json()
    ex, en, mc = r["results"]
    assert ex["reference"] and en["error_max"] < 1e-8 and abs(en["prob"] - ex["prob"]) < 1e-9
    assert mc["error"] is None and mc["error_max"] is not None
    assert [c["num_samples"] for c in r["curve"]] == [10, 40]
    assert_clean_error(client.post("/api/compare", json={"sentence": "these are the yellow objects",
                                                         "scene": "s003", "samples": [10 ** 6]}), 400, "20000")


# ---------------------------------------------------------------------------- bad requests

def test_bad_requests_get_clear_messages(client):
    assert_clean_error(client.post("/api/look", content=b"{not json", headers={"content-type": "application/json"}),
                       400, "not JSON")
    assert_clean_error(client.post("/api/look", json=[1, 2]), 400, "JSON object")
    assert_clean_error(client.post("/api/look", json={"scene": "s003"}), 400, "type a sentence")
    assert_clean_error(client.post("/api/look", json={"sentence": "x" * 1000, "scene": "s003"}), 400, "longer than")
    assert_clean_error(client.post("/api/look", json={"sentence": "the lemon one", "scene": "nope"}), 404, "no scene")
    assert_clean_error(client.post("/api/teach", json={"sentence": SENTENCE, "scene": "s003", "objects": "s1"}),
                       400, "list of object ids")
    assert_clean_error(client.post("/api/teach", json={"sentence": SENTENCE, "scene": "s003", "objects": ["s99"]}),
                       404, "no object")
    assert_clean_error(client.post("/api/answer", json={"sentence": SENTENCE, "scene": "s003", "object": "s1",
                                                        "answer": "maybe"}), 400, "true (yes) or false")
    assert_clean_error(client.post("/api/ask", json={"sentence": "?!", "scene": "s003"}), 400,
                       "no reading")
    assert_clean_error(client.get("/api/nothing-here"), 404, "no such address")
    assert_clean_error(client.get("/api/look"), 405, "")


def test_no_path_from_a_request_leaves_the_server_folders(client, tmp_path):
    for url in ["/static/../app.py", "/static/%2e%2e/app.py", "/static/..%2fapp.py",
                "/static/%2e%2e%2f%2e%2e%2fpyproject.toml", "/api/scene/..%2f..%2fetc%2fpasswd/image.png"]:
        r = client.get(url)
        assert r.status_code == 404, url
        assert "import" not in r.text and "Traceback" not in r.text
    assert client.get("/static/app.js").status_code == 200
    for name in ["../evil", "a/b", "/tmp/evil", "..", ".hidden", "", "x" * 65, 3]:
        assert_clean_error(client.post("/api/save", json={"name": name}), 400, "model name")
    assert not (tmp_path / "evil").exists() and not (tmp_path / "models" / "a").exists()


def test_uploads_are_bounded_and_validated(client, data, tmp_path):
    from gal_ppl.data.rgbd import load_frame
    from gal_ppl.perception.cloud_io import cloud_from_frame, write_pcd

    scene = data.scene("s003")
    pcd = tmp_path / "mine.pcd"
    write_pcd(pcd, cloud_from_frame(load_frame(scene)))
    r = client.post("/api/upload", files={"cloud": ("mine.pcd", pcd.read_bytes())})
    assert r.status_code == 200, r.text
    info = r.json()
    assert info["id"].startswith("upload-") and len(info["objects"]) == len(scene.objects)
    assert client.get(f"/api/scene/{info['id']}/image.png").status_code == 200
    look = client.post("/api/look", json={"sentence": "these are the yellow objects", "scene": info["id"]}).json()
    assert len(look["selected"]) == 1
    # an unorganized cloud has no image: its points are drawn, and the click points still hit
    import numpy as np

    from gal_ppl.perception.cloud_io import Cloud

    flat = cloud_from_frame(load_frame(scene))
    ok = np.isfinite(flat.flat_points()).all(axis=1)
    loose = tmp_path / "loose.pcd"
    write_pcd(loose, Cloud(points=flat.flat_points()[ok][::3].copy(), colors=flat.flat_colors()[ok][::3].copy()))
    info = client.post("/api/upload", files={"cloud": ("loose.pcd", loose.read_bytes())}).json()
    assert len(info["objects"]) >= 3, info
    import io

    from PIL import Image

    lab = np.asarray(Image.open(io.BytesIO(client.get(f"/api/scene/{info['id']}/labels.png").content)))
    for j, o in enumerate(info["objects"]):
        assert o["point"] is not None and lab[o["point"][1], o["point"][0], 0] == j + 1
    assert client.get(f"/api/scene/{info['id']}/image.png").status_code == 200
    # the RGB-D frame route
    r = client.post("/api/upload", files={"color": ("c.png", scene.color_path.read_bytes()),
                                          "depth": ("d.png", scene.depth_path.read_bytes())})
    assert r.status_code == 200, r.text
    # invalid files: the loaders' messages, naming the uploaded file, not a server path
    r = client.post("/api/upload", files={"cloud": ("broken.pcd", b"# .PCD v0.7\nFIELDS x y z\nDATA ascii\n")})
    assert_clean_error(r, 400, "broken.pcd")
    assert str(tmp_path) not in r.json()["error"]
    assert_clean_error(client.post("/api/upload", files={"cloud": ("x.obj", b"v 0 0 0")}), 400, ".pcd or .ply")
    assert_clean_error(client.post("/api/upload", files={"color": ("c.png", b"not a png"),
                                                         "depth": ("d.png", b"not a png")}), 400, "c.png")
    assert_clean_error(client.post("/api/upload", files={"other": ("a", b"1")}), 400, "upload a .pcd")
    # size: over the limit by Content-Length, and no Content-Length at all
    assert_clean_error(client.post("/api/upload", files={"cloud": ("big.pcd", b"0" * (9 * 1024 * 1024))}),
                       413, "over the limit")

    def chunks():
        yield b"--x\r\n"

    assert_clean_error(client.post("/api/upload", content=chunks(),
                                   headers={"content-type": "multipart/form-data; boundary=x"}),
                       411, "Content-Length")


def test_serve_binds_to_loopback_by_default():
    from gal_ppl.cli import build_parser

    args = build_parser().parse_args(["serve"])
    assert args.host == "127.0.0.1" and args.model is None and args.port == 8000


# ---------------------------------------------------------------------------- ask me

FORMS = ["λx.color(x,red)", "λx.color(x,NEW0)", "λx.shape(x,cube)", "λx.color(x,red) ∧ shape(x,cube)"]


def tiny_problem():
    from gal_ppl.grounding import GroundingProblem
    from gal_ppl.logic import parse_lf

    prior = torch.log_softmax(torch.tensor([0.4, 0.1, -0.2, -1.0], dtype=torch.float64), 0)
    logits = torch.tensor([[2.0, -0.5, 0.3], [-1.0, 1.5, 0.0], [0.2, 0.1, 3.0]], dtype=torch.float64)
    return GroundingProblem([parse_lf(f) for f in FORMS], prior, ["NEW0", "cube", "red"], logits,
                            ["a", "b", "c"])


def brute_force_gain(problem, j):
    """I(Z; A_j) from the joint P(z, w_j) over every world of object j's classifiers."""
    from gal_ppl.logic import evaluate

    names = problem.classifiers
    p = torch.sigmoid(problem.logits[j]).tolist()
    prior = problem.log_prior.exp().tolist()
    joint = [[0.0, 0.0] for _ in FORMS]  # [z][a]
    for bits in itertools.product([False, True], repeat=len(names)):
        pw = math.prod(p[k] if b else 1 - p[k] for k, b in enumerate(bits))
        truth = {(c, "o"): b for c, b in zip(names, bits)}
        for i, z in enumerate(problem.logical_forms):
            a = int("o" in evaluate(z, ["o"], truth))
            joint[i][a] += prior[i] * pw
    pa = [sum(row[a] for row in joint) for a in (0, 1)]
    mi = 0.0
    for i in range(len(FORMS)):
        for a in (0, 1):
            if joint[i][a] > 0:
                mi += joint[i][a] * math.log2(joint[i][a] / (prior[i] * pa[a]))
    return mi, pa[1]


def test_expected_information_gain_matches_brute_force():
    prob = tiny_problem()
    gains = information_gains(prob)
    for j, g in enumerate(gains):
        mi, p_yes = brute_force_gain(prob, j)
        assert g["gain_bits"] == pytest.approx(mi, abs=1e-9)
        assert g["p_yes"] == pytest.approx(p_yes, abs=1e-9)
        assert g["gain_bits"] <= entropy_bits(prob.log_prior.exp()) + 1e-12
    q = best_question(prob)
    assert q["gain_bits"] == max(g["gain_bits"] for g in gains)
    assert q["object"] == max(gains, key=lambda g: g["gain_bits"])["object"]
    # a settled meaning leaves nothing to learn: every gain is zero
    from gal_ppl.grounding import GroundingProblem

    sure = GroundingProblem(prob.logical_forms, torch.log(torch.tensor([1.0, 1e-300, 1e-300, 1e-300],
                                                                          dtype=torch.float64)),
                            prob.classifiers, prob.logits, prob.object_ids)
    assert max(g["gain_bits"] for g in information_gains(sure)) < 1e-9


# ---------------------------------------------------------------------------- the cached default model

def test_the_default_model_records_the_pages_extractor(data, tmp_path):
    """The page's data is featurised by ``SERVE_EXTRACTOR`` (the binned shape extents) and the
    default model records it, so an uploaded scene is featurised alike."""
    from gal_ppl.perception import get_extractor
    from gal_ppl.serve import defaults

    assert defaults.SERVE_EXTRACTOR == "fast-bins"
    dims = get_extractor(defaults.SERVE_EXTRACTOR).dims()
    model, _ = defaults.default_model(data, cache=tmp_path)
    assert model.extractor == defaults.SERVE_EXTRACTOR
    assert model.bank.mean["shape"].shape == (dims["shape"],)
    scene = data.scenes[sorted(data.scenes)[0]]
    assert all(o.features["shape"].shape == (dims["shape"],) for o in scene.objects)


def test_default_model_cache_key_names_the_code_version_and_the_data(data, tmp_path, monkeypatch):
    """An upgraded install (another ``__version__``) or changed features is another cache
    folder, not the old bank; the same code and data load the folder built before."""
    import copy

    from gal_ppl.serve import defaults

    m1, f1 = defaults.default_model(data, cache=tmp_path)
    assert (f1 / "model.json").exists()
    m2, f2 = defaults.default_model(data, cache=tmp_path)
    assert f2 == f1
    assert torch.equal(m2.parser.weights, m1.parser.weights)
    key = defaults.model_key(data)
    assert f1.name.endswith(defaults.model_digest(data))
    assert defaults.model_digest(data, known=["red"]) != defaults.model_digest(data)
    assert key["version"] == defaults.__version__ and key["split_seed"] == defaults.SPLIT_SEED
    monkeypatch.setattr(defaults, "__version__", key["version"] + ".post1")
    _, f3 = defaults.default_model(data, cache=tmp_path)
    assert f3 != f1 and (f3 / "model.json").exists()
    monkeypatch.undo()
    changed = copy.deepcopy(data)
    sid = sorted(changed.scenes)[0]
    obj = changed.scenes[sid].objects[0]
    ch = sorted(obj.features)[0]
    obj.features[ch] = obj.features[ch] + 1e-3
    assert defaults.model_key(changed)["features"] != key["features"]
    changed2 = copy.deepcopy(data)
    changed2.config = {**changed2.config, "seed": "another"}
    assert defaults.model_key(changed2) != key
