"""gal serve's strategy panel (issue 22, item 6), at the API level: exact by both methods beside
MC-SAT on a seeded relational scene. The lifted answer is checked against an independent
inclusion-exclusion at 40 digits (benchmarks/mcsat_scale.py's ``reference``), conditioning
against lifted where conditioning fits, and a refusal is a row with its cost, not a failed request.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("starlette")
pytest.importorskip("httpx2")
pytest.importorskip("mpmath")

from serve_data import data, session, toys  # noqa: E402, F401 (shared fixtures)

from gal_ppl.serve import create_app  # noqa: E402
from gal_ppl.serve.strategy_panel import panel_problem  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from mcsat_scale import reference  # noqa: E402


@pytest.fixture
def client(session, tmp_path):
    from starlette.testclient import TestClient

    app = create_app(session, max_upload_bytes=1024 * 1024, upload_dir=tmp_path / "uploads")
    return TestClient(app, raise_server_exceptions=False, base_url="http://127.0.0.1:8000")


def test_the_panel_shows_both_exact_methods_beside_mcsat_at_20_objects(client):
    r = client.post("/api/strategy_panel", json={"num_objects": 20, "pointed": 2, "seed": 0})
    assert r.status_code == 200, r.text
    r = r.json()
    cond, lifted, mc, sampler = r["results"]
    assert [x["spec"] for x in r["results"]] == ["exact:method=condition", "exact:method=lifted", "mcsat",
                                                 "mcsat:lifted=false"]
    assert r["pointed"] == ["o0", "o1"] and r["reference"] == "exact:method=lifted"
    # conditioning on 2^20 rows is refused, and the row says what it would cost, as its own fields
    assert cond["status"] == "refused" and "costs" in cond["error"] and "20 objects" in cond["error"]
    assert cond["refused"] and cond["method"] == "conditioning" and cond["cost"] == 2 ** 20 * 400
    assert cond["cost"] > cond["max_cost"] and "conditioning on the shared atoms" in cond["rules"]
    assert lifted["method"] == "lifted" and lifted["log_bound"] == 0 and 0 < lifted["cost"] <= lifted["max_cost"]
    assert any("inclusion-exclusion" in rule for rule in lifted["rules"])
    assert mc["method"] == "mcsat: lifted sum" and sampler["method"].startswith("mcsat: importance sampling")
    assert "witness" in sampler["method"] and sampler["log_likelihood_se"] > 0
    # lifted is exact: against an independent 40-digit inclusion-exclusion
    assert lifted["status"] == "exact" and lifted["reference"] and "lifted" in lifted["plan"]
    ll_ref, red_ref = reference(panel_problem(20, 2, 0))
    assert abs(lifted["log_likelihood"] - ll_ref) < 1e-9
    top = sorted(range(20), key=lambda i: -red_ref[i])[:5]
    assert [o for o, _ in lifted["top_witnesses"]] == [f"o{i}" for i in top]
    assert np.allclose([p for _, p in lifted["top_witnesses"]], red_ref[top], atol=1e-9)
    # MC-SAT: the default answers the safe form by the lifted sum inside it; the sampler alone
    # gives an estimate, labelled converged or not, with its error against exact
    assert mc["status"].startswith("converged") and "exact by the lifted sum" in mc["plan"]
    assert mc["error_max"] < 1e-9
    assert sampler["error"] is None and sampler["error_max"] is not None
    assert sampler["status"].startswith("converged") or sampler["status"].startswith("NOT converged")
    assert "importance sampling" in sampler["plan"] and sampler["log_likelihood"] <= 0
    if sampler["status"].startswith("converged"):
        assert sampler["error_max"] <= 0.05


def test_where_conditioning_fits_both_exact_methods_agree(client):
    r = client.post("/api/strategy_panel", json={"num_objects": 8, "pointed": 3, "seed": 4,
                                                 "specs": ["exact:method=condition", "exact:method=lifted"]})
    assert r.status_code == 200, r.text
    cond, lifted = r.json()["results"]
    assert cond["status"] == "exact" == lifted["status"] and "condition" in cond["plan"]
    assert abs(cond["log_likelihood"] - lifted["log_likelihood"]) < 1e-9 and cond["error_max"] < 1e-9


@pytest.mark.parametrize("body,fragment", [
    ({"num_objects": 5, "pointed": 6}, "pointed"),
    ({"num_objects": 1000}, "num_objects"),
    ({"specs": ["mcsat:num_samples=abc"]}, "specs"),
    ({"colour": 1}, "colour"),
])
def test_bad_panel_requests_get_clear_messages(client, body, fragment):
    r = client.post("/api/strategy_panel", json=body)
    assert r.status_code == 400 and fragment in r.json()["error"]
