"""Random JSON posted to every route of gal serve (hypothesis): never a 500, and after a 4xx
nothing has changed (weights, lessons, taught words, scenes, the models folder).

Bodies are drawn three ways: any JSON value (nested, of any type), an object with the route's
own field names holding values of any type, and raw bytes. Requests that happen to be valid
may change the state (200); only refused ones are checked for it.
"""

from __future__ import annotations

import json

import pytest

pytest.importorskip("starlette")
pytest.importorskip("httpx2")
pytest.importorskip("pydantic")
hypothesis = pytest.importorskip("hypothesis")

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402
from serve_data import (  # noqa: E402, F401 (data, session, toys: shared fixtures)
    data,
    session,
    tiny_toys,
    toys,
)
from test_serve_guard import fingerprint, make_client  # noqa: E402

from gal_ppl.serve.schemas import SCHEMAS  # noqa: E402

FIELDS = sorted({f for s in SCHEMAS.values() for f in s.model_fields} | {"known", "extra"})
scalars = (st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats(allow_nan=False, allow_infinity=False)
           | st.text(max_size=12) | st.sampled_from(["s003", "s2", "exact", "mcsat:num_samples=abc", "nl\n",
                                                       "these are the yellow objects", "", "\x00", "glorp"]))
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=6), inner,
                                                                                             max_size=4),
                      max_leaves=12)
shaped = st.dictionaries(st.sampled_from(FIELDS), values, max_size=5)
bodies = (shaped.map(lambda d: json.dumps(d).encode()) | values.map(lambda v: json.dumps(v).encode())
          | st.binary(max_size=64) | st.integers(1, 400).map(lambda n: b"[" * n + b"]" * n))
ROUTES = sorted(SCHEMAS)


@pytest.fixture
def client(session, tmp_path):
    return make_client(session, tmp_path)


@pytest.mark.parametrize("route", ROUTES)
def test_random_json_never_500_and_a_refusal_changes_nothing(client, session, route):
    @settings(max_examples=60, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
    @given(body=bodies)
    def run(body):
        before = fingerprint(session)
        r = client.post(route, content=body, headers={"content-type": "application/json"})
        assert r.status_code != 500 and r.status_code < 500, (route, body, r.text)
        assert "error" in r.json() or r.status_code == 200
        if 400 <= r.status_code < 500:
            assert fingerprint(session) == before, (route, body, r.text)

    run()


def test_random_uploads_and_reads_never_500(client, session):
    """The upload form (random fields and files, with the page's token) and the GET routes
    (random scene ids and highlights)."""
    tok = client.get("/api/state").json()["upload_token"]
    names = st.sampled_from(["cloud", "color", "depth", "fx", "fy", "cx", "cy", "depth_scale", "other"])

    @settings(max_examples=60, deadline=None, derandomize=True,
              suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
    @given(fields=st.dictionaries(names, st.text(max_size=10), max_size=4),
           files=st.dictionaries(names, st.tuples(st.sampled_from(["a.pcd", "b.png", "c.ply", "x"]),
                                                  st.binary(max_size=64)), max_size=3),
           sid=st.text(max_size=12), hl=st.text(max_size=12))
    def run(fields, files, sid, hl):
        before = fingerprint(session)
        r = client.post("/api/upload", data=fields, files=files or None, headers={"x-gal-token": tok})
        assert r.status_code < 500, (fields, files, r.text)
        if r.status_code >= 400:
            assert fingerprint(session) == before
        from urllib.parse import quote

        sid = quote(sid, safe="")
        for url in [f"/api/scene/{sid}", f"/api/scene/{sid}/image.png", f"/api/scene/{sid}/labels.png"]:
            r = client.get(url, params={"highlight": hl})
            assert r.status_code < 500, (url, r.text)
        assert client.get("/api/scene/s003/image.png", params={"highlight": hl}).status_code == 200

    run()
