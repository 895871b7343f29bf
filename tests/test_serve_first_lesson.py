"""A lesson pays for itself only: what a lesson's code loads on first use is loaded with the
server (``gal_ppl.serve.session``), and ``gal serve`` freezes the loaded model out of the
collector's way after building its session (:func:`gal_ppl.serve.session.freeze_loaded`), so a
lesson's full collection does not walk it. The last test runs the command itself, its server replaced by a probe."""

from __future__ import annotations

import gc
import subprocess
import sys

import pytest

pytest.importorskip("starlette")

from serve_data import data, session, toys  # noqa: E402, F401


def test_the_server_module_loads_what_numpy_unique_imports_on_first_use():
    code = ("import sys, numpy as np\n"
            "import gal_ppl.serve.session\n"
            "before = set(sys.modules)\n"
            "np.unique(np.array([0.5, 0.25, 0.5]))\n"
            "print(sorted(set(sys.modules) - before))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    assert out.stdout.strip() == "[]", out.stdout


def test_freezing_moves_a_sessions_loaded_model_out_of_the_collectors_generations(session):
    from gal_ppl.serve.session import freeze_loaded

    assert id(session.model) in {id(o) for o in gc.get_objects()}   # a session alone freezes nothing
    freeze_loaded()
    try:
        assert gc.get_freeze_count() > 0
        tracked = {id(o) for o in gc.get_objects()}
        for part in (session.model, session.model.parser, session.model.bank, session._initial):
            assert id(part) not in tracked
    finally:
        gc.unfreeze()    # the rest of the test process collects as usual


def test_gal_serve_freezes_its_loaded_model_before_it_serves(toys, tmp_path, monkeypatch):
    """The command itself, not only the function: ``gal serve`` must call :func:`freeze_loaded`
    after building its session and before the first request (uvicorn's run is where requests
    begin; it is replaced here by a probe that records the collector's state and returns)."""
    import uvicorn

    import gal_ppl.serve.app as serve_app
    from gal_ppl.cli import main

    seen = {}
    create_app = serve_app.create_app

    def keep_session(session, **kw):
        seen["session"] = session
        return create_app(session, **kw)

    def probe(self, sockets=None):
        seen["frozen"] = gc.get_freeze_count()
        seen["model tracked"] = id(seen["session"].model) in {id(o) for o in gc.get_objects()}
        for s in sockets or ():
            s.close()

    monkeypatch.setattr(serve_app, "create_app", keep_session)
    monkeypatch.setattr(uvicorn.Server, "run", probe)
    gc.unfreeze()
    try:
        assert main(["serve", str(toys[1]), "--data", str(toys[0]), "--port", "0", "--quiet",
                     "--cache", str(tmp_path / "cache")]) == 0
    finally:
        gc.unfreeze()
    assert seen["frozen"] > 0, "gal serve served without freezing the loaded model (freeze_loaded not called)"
    assert not seen["model tracked"]
