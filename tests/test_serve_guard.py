"""gal serve's request layer: host allow-list, cross-site refusal, body limits counted while the
body arrives, strict schemas; and undo/reset semantics (``taught_words``).

Every refused request is checked to change nothing: the model's weights, the lessons, the
scenes, the taught words and the models folder are compared before and after.
"""

from __future__ import annotations

import hashlib

import pytest
import torch

pytest.importorskip("starlette")
pytest.importorskip("httpx2")
pytest.importorskip("pydantic")

from serve_data import (  # noqa: E402, F401 (data, session, toys: shared fixtures)
    LESSONS,
    SENTENCE,
    data,
    purple,
    session,
    toys,
)

from gal_ppl.errors import GalError  # noqa: E402
from gal_ppl.serve import create_app  # noqa: E402
from gal_ppl.serve.guard import allowed_hosts, machine_addresses, parse_host  # noqa: E402

PORT = 8000
BASE = f"http://127.0.0.1:{PORT}"


def make_client(session, tmp_path, base=BASE, hosts=None):
    from starlette.testclient import TestClient

    hosts = allowed_hosts("127.0.0.1", PORT) if hosts is None else hosts
    app = create_app(session, max_upload_bytes=8 * 1024 * 1024, upload_dir=tmp_path / "uploads", hosts=hosts)
    return TestClient(app, raise_server_exceptions=False, base_url=base)


@pytest.fixture
def client(session, tmp_path):
    return make_client(session, tmp_path)


def fingerprint(session) -> str:
    """Everything a request could change, hashed."""
    h = hashlib.sha256()
    for t in [session.model.parser.weights] + list(session.model.bank.parameters()):
        h.update(t.detach().double().cpu().numpy().tobytes())
    h.update(repr(sorted(session.model.parser.known_words())).encode())
    h.update(repr(session.lessons()).encode())
    h.update(repr(sorted(session.taught_words)).encode())
    h.update(repr(sorted(session.scenes)).encode())
    folder = session.models_dir
    h.update(repr(sorted(str(p) for p in folder.rglob("*")) if folder.exists() else []).encode())
    return h.hexdigest()


def token(client) -> str:
    return client.get("/api/state").json()["upload_token"]


def pcd_bytes(data, tmp_path) -> bytes:
    from gal_ppl.data.rgbd import load_frame
    from gal_ppl.perception.cloud_io import cloud_from_frame, write_pcd

    path = tmp_path / "mine.pcd"
    write_pcd(path, cloud_from_frame(load_frame(data.scene("s003"))))
    return path.read_bytes()


WRITES = [("/api/teach", {"sentence": SENTENCE, "scene": "s003", "objects": ["s2", "s5"]}),
          ("/api/reset", {}), ("/api/undo", {}), ("/api/save", {"name": "stolen"}),
          ("/api/look", {"sentence": "these are the yellow objects", "scene": "s003"}),
          ("/api/ask", {"sentence": SENTENCE, "scene": "s003"}),
          ("/api/answer", {"sentence": SENTENCE, "scene": "s003", "object": "s2", "answer": True}),
          ("/api/compare", {"sentence": "these are the yellow objects", "scene": "s003"})]


# ---------------------------------------------------------------------------- host names

def test_parse_host():
    assert parse_host("LocalHost:8000") == ("localhost", 8000)
    assert parse_host("[::1]:80") == ("::1", 80)
    assert parse_host("127.0.0.1") == ("127.0.0.1", None)
    for bad in ["", ":80", "a:b", "[::1", "[nothost]:80", "a:80:90", "a:1234567", "[::1]x"]:
        assert parse_host(bad) is None, bad


def test_allowed_hosts_for_loopback_and_other_binds():
    loop = allowed_hosts("127.0.0.1", 8000)
    assert loop == [("127.0.0.1", 8000), ("::1", 8000), ("localhost", 8000)]
    wide = allowed_hosts("0.0.0.0", 8000, ["classroom.example", "lab.example:9000"])
    assert set(loop) <= set(wide)
    assert ("classroom.example", 8000) in wide and ("lab.example", 9000) in wide
    assert {(a, 8000) for a in machine_addresses()} <= set(wide)
    with pytest.raises(GalError, match="allow-host"):
        allowed_hosts("0.0.0.0", 8000, ["bad name/x"])


def test_foreign_host_names_are_refused_on_every_route(client, session):
    before = fingerprint(session)
    for host in ["rebind.example:8000", "rebind.example", "127.0.0.1:9999", "localhost", "127.0.0.2:8000",
                 "[::2]:8000", "evil.localhost:8000", ""]:
        for method, url in [("GET", "/"), ("GET", "/api/state"), ("GET", "/api/scene/s003/image.png"),
                            ("GET", "/static/app.js")]:
            r = client.request(method, url, headers={"host": host})
            assert r.status_code == 421 and "host name" in r.json()["error"], (host, url, r.status_code)
        for url, body in WRITES:
            r = client.post(url, json=body, headers={"host": host})
            assert r.status_code == 421, (host, url)
    assert fingerprint(session) == before
    for host in ["127.0.0.1:8000", "localhost:8000", "LOCALHOST:8000", "[::1]:8000"]:
        assert client.get("/api/state", headers={"host": host}).status_code == 200, host


def test_wildcard_bind_answers_the_printed_loopback_link_and_allowed_names(session, tmp_path):
    from gal_ppl.commands.serve import link

    assert link("0.0.0.0", 8000) == "http://127.0.0.1:8000/"
    assert link("::", 8000) == "http://[::1]:8000/"
    assert link("127.0.0.1", 8000) == "http://127.0.0.1:8000/"
    hosts = allowed_hosts("0.0.0.0", PORT, ["classroom.example"])
    c = make_client(session, tmp_path, base=link("0.0.0.0", PORT).rstrip("/"), hosts=hosts)
    assert c.get("/api/state").status_code == 200
    assert c.get("/api/state", headers={"host": f"classroom.example:{PORT}"}).status_code == 200
    assert c.get("/api/state", headers={"host": f"rebind.example:{PORT}"}).status_code == 421


# ---------------------------------------------------------------------------- cross-site requests

def test_foreign_pages_get_403_and_change_nothing(client, session, data, tmp_path):
    pcd = pcd_bytes(data, tmp_path)
    tok = token(client)
    before = fingerprint(session)
    foreign = [{"origin": "http://evil.example"}, {"origin": "http://127.0.0.1:9999"},
               {"origin": "null"}, {"origin": "https://127.0.0.1:8000"},
               {"sec-fetch-site": "cross-site"}, {"sec-fetch-site": "same-site"},
               {"origin": BASE, "sec-fetch-site": "cross-site"}]
    for headers in foreign:
        for url, body in WRITES:
            r = client.post(url, json=body, headers=headers)
            assert r.status_code == 403 and "refused" in r.json()["error"], (url, headers, r.text)
        r = client.post("/api/upload", files={"cloud": ("a.pcd", pcd)}, headers={**headers, "x-gal-token": tok})
        assert r.status_code == 403, headers
        assert client.get("/api/state", headers=headers).status_code == 403, headers
    # a no-cors form post: text/plain, or no content type at all
    for url, body in WRITES:
        for ctype in ["text/plain", "application/x-www-form-urlencoded", "multipart/form-data; boundary=x", None]:
            headers = {"content-type": ctype} if ctype else {}
            r = client.post(url, content=b'{"sentence": "x", "scene": "s003"}', headers=headers)
            assert r.status_code == 415 and "application/json" in r.json()["error"], (url, ctype)
    # an upload without the page's token, or a wrong one
    for headers in [{}, {"x-gal-token": "guess"}, {"x-gal-token": tok[:-1]}]:
        r = client.post("/api/upload", files={"cloud": ("a.pcd", pcd)}, headers=headers)
        assert r.status_code == 403 and "token" in r.json()["error"], headers
    assert fingerprint(session) == before
    assert not (tmp_path / "uploads").exists() or not any((tmp_path / "uploads").iterdir())
    # the page itself (same origin, as a browser sends it) and a plain client are served
    same = {"origin": BASE, "sec-fetch-site": "same-origin"}
    assert client.post("/api/look", json=WRITES[4][1], headers=same).status_code == 200
    assert client.post("/api/look", json=WRITES[4][1], headers={"sec-fetch-site": "none"}).status_code == 200
    assert client.post("/api/look", json=WRITES[4][1],
                       headers={"content-type": "application/json; charset=utf-8"}).status_code == 200
    r = client.post("/api/upload", files={"cloud": ("a.pcd", pcd)}, headers={**same, "x-gal-token": tok})
    assert r.status_code == 200, r.text
    # a top-level navigation to the page from another site still opens it (it changes nothing)
    assert client.get("/", headers={"sec-fetch-site": "cross-site"}).status_code == 200


# ---------------------------------------------------------------------------- body limits

def test_json_bodies_are_cut_off_while_they_arrive(client, session):
    from gal_ppl.serve.app import MAX_JSON_BYTES

    before = fingerprint(session)
    sent = []

    def chunks(total):
        n = 0
        yield b'{"sentence": "'
        while n < total:
            sent.append(1)
            n += 16 * 1024
            yield b"a" * (16 * 1024)
        yield b'", "scene": "s003"}'

    r = client.post("/api/look", content=chunks(4 * 1024 * 1024), headers={"content-type": "application/json"})
    assert r.status_code == 413 and "limit" in r.json()["error"]
    # a declared length over the limit is refused before a byte is read
    r = client.post("/api/look", content=b"{" + b" " * MAX_JSON_BYTES + b"}",
                    headers={"content-type": "application/json"})
    assert r.status_code == 413
    assert fingerprint(session) == before


def test_uploads_are_counted_even_when_the_length_lies(client, session, tmp_path):
    before = fingerprint(session)
    tok = token(client)
    body = b"--x\r\nContent-Disposition: form-data; name=\"cloud\"; filename=\"a.pcd\"\r\n\r\n"

    def chunks():
        yield body
        for _ in range(256):
            yield b"0" * (64 * 1024)   # 16 MiB, twice the limit
        yield b"\r\n--x--\r\n"

    r = client.post("/api/upload", content=chunks(),
                    headers={"content-type": "multipart/form-data; boundary=x", "content-length": "1000",
                             "x-gal-token": tok})
    assert r.status_code == 413 and "request body over the limit" in r.json()["error"], r.text
    assert fingerprint(session) == before


# ---------------------------------------------------------------------------- strict input

BAD = [
    ("/api/teach", {"sentence": SENTENCE, "scene": "s003", "objects": None}, "objects"),
    ("/api/teach", {"sentence": SENTENCE, "scene": "s003", "objects": [True]}, "objects[0]"),
    ("/api/teach", {"sentence": SENTENCE, "scene": "s003", "objects": [1]}, "objects[0]"),
    ("/api/teach", {"sentence": SENTENCE, "scene": "s003", "objects": {"s2": 1}}, "objects"),
    ("/api/teach", {"sentence": SENTENCE, "scene": "s003", "objects": [], "known": ["s2"]}, "known"),
    ("/api/teach", {"sentence": 5, "scene": "s003", "objects": []}, "sentence"),
    ("/api/teach", {"sentence": "glorp\x00", "scene": "s003", "objects": []}, "sentence"),
    ("/api/teach", {"sentence": SENTENCE, "scene": ["s003"], "objects": []}, "scene"),
    ("/api/look", {"sentence": SENTENCE}, "scene"),
    ("/api/look", {"sentence": SENTENCE, "scene": "s003", "extra": 1}, "unknown field"),
    ("/api/answer", {"sentence": SENTENCE, "scene": "s003", "object": "s2", "answer": 1}, "answer"),
    ("/api/answer", {"sentence": SENTENCE, "scene": "s003", "object": "s2", "answer": "true"}, "answer"),
    ("/api/answer", {"sentence": SENTENCE, "scene": "s003", "object": ["s2"], "answer": True}, "object"),
    ("/api/compare", {"sentence": SENTENCE, "scene": "s003", "samples": "25"}, "samples"),
    ("/api/compare", {"sentence": SENTENCE, "scene": "s003", "samples": [25.0]}, "samples[0]"),
    ("/api/compare", {"sentence": SENTENCE, "scene": "s003", "samples": [True]}, "samples[0]"),
    ("/api/compare", {"sentence": SENTENCE, "scene": "s003", "specs": ["mcsat:num_samples=abc"]}, "specs[0]"),
    ("/api/compare", {"sentence": SENTENCE, "scene": "s003", "specs": ["mcsat:chains=1e9"]}, "specs[0]"),
    ("/api/compare", {"sentence": SENTENCE, "scene": "s003", "specs": ["mcsat:burn_in=99999999"]}, "specs[0]"),
    ("/api/compare", {"sentence": SENTENCE, "scene": "s003", "specs": ["mcsat:nope=1"]}, "specs[0]"),
    ("/api/compare", {"sentence": SENTENCE, "scene": "s003", "specs": ["auto:mcsat=1"]}, "specs[0]"),
    ("/api/compare", {"sentence": SENTENCE, "scene": "s003", "specs": ["exact:chunk"]}, "specs[0]"),
    ("/api/compare", {"sentence": SENTENCE, "scene": "s003", "specs": ["nosuch"]}, "specs[0]"),
    ("/api/compare", {"sentence": SENTENCE, "scene": "s003", "specs": []}, "specs"),
    ("/api/compare", {"sentence": SENTENCE, "scene": "s003", "specs": "exact"}, "specs"),
    ("/api/save", {"name": "nl\n"}, "name"),
    ("/api/save", {"name": "a\n"}, "name"),
    ("/api/save", {"name": ["x"]}, "name"),
    ("/api/save", {}, "name"),
    ("/api/undo", {"x": 1}, "unknown field"),
    ("/api/reset", {"lessons": 0}, "unknown field"),
]


@pytest.mark.parametrize("url,body,field", BAD, ids=[f"{u}-{i}" for i, (u, _, _) in enumerate(BAD)])
def test_wrong_types_and_fields_are_refused_naming_the_field(client, session, url, body, field):
    before = fingerprint(session)
    r = client.post(url, json=body)
    assert r.status_code == 400, (url, body, r.text)
    assert f"'{field}'" in r.json()["error"] or field in r.json()["error"], r.json()
    assert fingerprint(session) == before
    assert not list(session.models_dir.glob("*")) if session.models_dir.exists() else True


def test_bodies_that_are_not_plain_json_objects(client, session):
    before = fingerprint(session)
    j = {"content-type": "application/json"}
    for raw, fragment in [(b"[" * 50 + b"]" * 50, "nested"), (b'{"a": ' * 20 + b"1" + b"}" * 20, "nested"),
                          (b'{"sentence": NaN, "scene": "s003"}', "NaN"), (b"\xff\xfe", "UTF-8"),
                          (b"[1, 2]", "JSON object"), (b'"s"', "JSON object"), (b"{not json", "not JSON"),
                          (b'{"sentence": "\\ud800", "scene": "s003"}', "sentence")]:
        r = client.post("/api/look", content=raw, headers=j)
        assert r.status_code == 400 and fragment in r.json()["error"], (raw, r.text)
    assert fingerprint(session) == before
    # a saved name is checked with fullmatch: nothing is created for "nl\n"
    assert client.post("/api/save", json={"name": "nl\n"}).status_code == 400
    assert not session.models_dir.exists() or not any(session.models_dir.iterdir())


# ---------------------------------------------------------------------------- undo and reset

def test_undo_and_reset_take_the_taught_words_back(client, session, data):
    sid = LESSONS[0]
    r = client.post("/api/teach", json={"sentence": SENTENCE, "scene": sid, "objects": purple(data.scene(sid))})
    assert r.status_code == 200 and r.json()["taught_words"] == ["glorp"]
    assert client.get("/api/state").json()["taught_words"] == ["glorp"]
    r = client.post("/api/teach", json={"sentence": "these are the yellow objects", "scene": sid, "objects": []})
    assert r.json()["taught_words"] == ["glorp"]
    assert client.post("/api/undo", json={}).json()["taught_words"] == ["glorp"]
    assert client.post("/api/undo", json={}).json()["taught_words"] == []
    assert client.get("/api/state").json()["taught_words"] == []
    client.post("/api/teach", json={"sentence": SENTENCE, "scene": sid, "objects": purple(data.scene(sid))})
    assert client.post("/api/reset", json={}).json() == {"lessons": 0, "taught_words": []}
    assert client.get("/api/state").json()["taught_words"] == [] and session.taught_words == set()
    assert torch.is_tensor(session.model.parser.weights)
