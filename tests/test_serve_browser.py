"""gal serve end to end in a real headless Chromium (Playwright driving Debian's chromium).

The test starts ``gal serve MODEL --data DIR --port 0`` on 127.0.0.1, opens the page, and
does what a person would: types a sentence with a word the model has never seen ("glorp"),
clicks the purple objects of three scenes and presses Teach after each, then asks for the
word in a scene it was never taught on and checks that the page selects the purple objects
there. It answers one "Ask me" question truthfully, runs the inference comparison, and checks
that a bad request shows its message on the page. A screenshot of each step is written under
the test's tmp folder, and copied to docs/img/serve-*.png when GAL_UPDATE_SCREENSHOTS=1.

Skipped, saying why, when playwright or chromium is missing (``bash scripts/install_browser.sh``
installs chromium; ``pip install -e '.[dev]'`` installs playwright).
"""

from __future__ import annotations

import io
import json
import os
import shutil
import urllib.request
from pathlib import Path

import pytest
from serve_data import LESSONS, SENTENCE, UNSEEN, purple, tiny_toys

REPO = Path(__file__).resolve().parents[1]
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
ARGS = ["--no-sandbox", "--disable-gpu", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", "--no-first-run"]

try:
    from playwright.sync_api import sync_playwright
except ImportError:  # pragma: no cover - depends on the machine
    sync_playwright = None

pytestmark = [
    pytest.mark.skipif(sync_playwright is None, reason="playwright is not installed (pip install -e '.[dev]')"),
    pytest.mark.skipif(CHROMIUM is None, reason="no chromium browser on PATH (bash scripts/install_browser.sh)"),
]


@pytest.fixture(scope="module")
def server(tmp_path_factory, gal_serve, serve_cache):
    """``gal serve`` in a subprocess on 127.0.0.1 and a free port: yields (url, data)."""
    from gal_ppl.serve.defaults import load_data

    tmp = tmp_path_factory.mktemp("browser")
    data_dir, model_dir = tiny_toys(serve_cache, tmp / "model")
    data = load_data(data_dir, progress=False)
    with gal_serve([str(model_dir), "--data", str(data_dir), "--port", "0", "--cache", str(tmp / "cache"),
                    "--quiet"], tmp) as (url, _, _):
        yield url, data


def get_json(url: str):
    with urllib.request.urlopen(url, timeout=30) as r:
        return json.loads(r.read())


def click_scene_objects(page, url: str, sid: str, ids: list[str]) -> None:
    """Click objects ``ids`` of scene ``sid`` on the page's canvas (at the points the server
    gives, scaled to the canvas as drawn) and check the page lists exactly them."""
    info = get_json(f"{url}api/scene/{sid}")
    box = page.locator("#canvas").bounding_box()
    scale = box["width"] / page.evaluate("document.querySelector('#canvas').width")
    points = {o["id"]: o["point"] for o in info["objects"]}
    for oid in ids:
        x, y = points[oid]
        page.locator("#canvas").click(position={"x": x * scale, "y": y * scale})
    assert page.text_content("#clicked-ids") == (", ".join(ids) or "none")


def open_teaching_page(browser, url: str, timeout_ms: int = 60_000):
    """A new page of ``browser`` at ``url``, loaded, with the lessons' sentence typed, and what
    the tests do with it: ``(page, errors, do, show, click_objects)``. ``errors`` collects the
    page's script errors; ``do(fn)`` runs a page action and waits (up to ``timeout_ms``) until
    the page says it has finished it; ``show(sid)`` picks scene ``sid``; ``click_objects(sid,
    ids)`` is :func:`click_scene_objects` on this page."""
    page = browser.new_page(viewport={"width": 1500, "height": 1300})
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))

    def do(fn):
        n = int(page.evaluate("document.body.dataset.actions"))
        fn()
        page.wait_for_function(f"Number(document.body.dataset.actions) > {n}", timeout=timeout_ms)

    def show(sid: str):
        if page.input_value("#scene-select") != sid:
            do(lambda: page.select_option("#scene-select", sid))

    def click_objects(sid: str, ids: list[str]):
        click_scene_objects(page, url, sid, ids)

    page.goto(url)
    page.wait_for_selector("body[data-ready='1']", timeout=60_000)
    page.fill("#sentence", SENTENCE)
    return page, errors, do, show, click_objects


def test_teach_a_new_word_in_the_browser(server, tmp_path):
    url, data = server
    assert url.startswith("http://127.0.0.1:"), url  # loopback by default
    shots: list[Path] = []

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            page, errors, do, show, click_objects = open_teaching_page(browser, url)

            def shot(name: str):
                path = tmp_path / f"serve-{name}.png"
                page.screenshot(path=str(path), full_page=True)
                shots.append(path)

            # 1. three lessons: click the purple objects, press Teach
            for k, sid in enumerate(LESSONS, 1):
                show(sid)
                want = purple(data.scene(sid))
                click_objects(sid, want)
                do(lambda: page.click("#teach-btn"))
                assert page.text_content("#lesson-count") == str(k), page.text_content("#message")
                assert page.get_attribute("#selected-ids", "data-ids") == ",".join(want)
                shot(f"teach-{k}")
            assert "glorp → purple" in page.text_content("#lexemes")

            # 2. the word in a scene it was never taught on
            show(UNSEEN)
            do(lambda: page.click("#look-btn"))
            want = purple(data.scene(UNSEEN))
            assert page.get_attribute("#selected-ids", "data-ids") == ",".join(want)
            rows = page.locator("#objects tbody tr[data-selected='true']")
            assert [rows.nth(i).get_attribute("data-object") for i in range(rows.count())] == want
            shot("unseen")

            # 3. "ask me": answer the model's question truthfully; the answer is a lesson
            do(lambda: page.click("#ask-btn"))
            assert page.is_visible("#question")
            asked = page.get_attribute("#question", "data-object")
            assert asked in data.scene(UNSEEN).object_ids
            assert "expected gain" in page.text_content("#question-gain")
            shot("ask")
            do(lambda: page.click("#answer-yes" if asked in want else "#answer-no"))
            assert page.text_content("#lesson-count") == "4"
            assert not page.is_visible("#question")
            assert page.get_attribute("#selected-ids", "data-ids") == ",".join(want)

            # 4. inference side by side
            page.fill("#compare .spec >> nth=2", "mcsat:num_samples=200,chains=4,exact_components=false")
            page.fill("#samples", "25,100,400")
            do(lambda: page.click("#compare-btn"))
            specs = page.locator("#compare-table > tbody > tr")
            assert specs.count() == 3, page.text_content("#message")
            assert page.locator("#compare-plot svg circle").count() == 3
            shot("compare")

            # 5. a bad request shows its message on the page
            page.fill("#sentence", "")
            do(lambda: page.click("#look-btn"))
            assert "type a sentence" in page.text_content("#message.error")

            # 6. the lesson panel and the new words follow scene changes, undo and reset
            assert page.text_content("#taught-words") == "glorp"
            page.fill("#sentence", SENTENCE)
            show(LESSONS[0])
            click_objects(LESSONS[0], purple(data.scene(LESSONS[0])))
            do(lambda: page.click("#teach-btn"))
            assert page.is_visible("#lesson") and page.text_content("#lesson-count") == "5"
            show(UNSEEN)
            assert not page.is_visible("#lesson")          # it described a lesson on another scene
            show(LESSONS[0])
            do(lambda: page.click("#teach-btn"))
            assert page.is_visible("#lesson")
            do(lambda: page.click("#undo-btn"))
            assert not page.is_visible("#lesson") and page.text_content("#lesson-count") == "5"
            assert page.text_content("#taught-words") == "glorp"
            do(lambda: page.click("#reset-btn"))
            assert page.text_content("#lesson-count") == "0" and page.text_content("#taught-words") == "none"
            assert get_json(url + "api/state")["taught_words"] == []
            assert not errors, errors
        finally:
            browser.close()

    assert all(s.stat().st_size > 10_000 for s in shots)
    if os.environ.get("GAL_UPDATE_SCREENSHOTS") == "1":
        from PIL import Image

        from gal_ppl.data.files import atomic_write_bytes

        out = REPO / "docs" / "img"
        for s in shots:  # 128 colours: a third of the size, no visible loss on this page
            buf = io.BytesIO()
            Image.open(s).convert("RGB").quantize(colors=128).save(buf, format="PNG", optimize=True)
            atomic_write_bytes(out / s.name, buf.getvalue())


FOREIGN_PAGE = """<!doctype html><html><body data-done="0"><script>
(async () => {
  const T = TARGET, out = [];
  const reqs = [["api/teach", {sentence: "these are the glorp objects", scene: SCENE, objects: OBJECTS}],
                ["api/reset", {}], ["api/undo", {}], ["api/save", {name: "stolen"}],
                ["api/look", {sentence: "these are the glorp objects", scene: SCENE}],
                ["api/ask", {sentence: "these are the glorp objects", scene: SCENE}],
                ["api/compare", {sentence: "these are the yellow objects", scene: SCENE}]];
  for (const [path, body] of reqs) {
    // a simple request (no preflight): what the issue's attack used
    try { await fetch(T + path, {method: "POST", mode: "no-cors", headers: {"Content-Type": "text/plain"},
                                 body: JSON.stringify(body)}); out.push("sent " + path); }
    catch (e) { out.push("blocked " + path); }
    // a JSON request: needs a preflight, which the server never answers
    try { await fetch(T + path, {method: "POST", headers: {"Content-Type": "application/json"},
                                 body: JSON.stringify(body)}); out.push("json sent " + path); }
    catch (e) { out.push("json blocked " + path); }
  }
  const fd = new FormData();
  fd.append("cloud", new Blob([CLOUD]), "a.pcd");
  try { await fetch(T + "api/upload", {method: "POST", mode: "no-cors", body: fd}); out.push("upload sent"); }
  catch (e) { out.push("upload blocked"); }
  try { const r = await fetch(T + "api/state"); out.push("read " + (await r.text()).slice(0, 40)); }
  catch (e) { out.push("read blocked"); }
  window.results = out;
  document.body.dataset.done = "1";
})();
</script></body></html>"""


def test_a_page_of_another_origin_changes_nothing(server, tmp_path):
    """A page served by a second local server (another port: same site, another origin; and
    under another name: another site) tries the cross-site requests of issue 24, and a
    rebinding name (Chromium's resolver maps it to 127.0.0.1) tries to load the page: the
    server's state, its models folder and its scenes are the same afterwards."""
    import http.server
    import threading

    url, data = server
    port = int(url.rstrip("/").rsplit(":", 1)[1])
    scene = data.scene(UNSEEN)
    before = get_json(url + "api/state")
    models = Path(before["models_dir"])
    saved_before = sorted(p.name for p in models.iterdir()) if models.exists() else []
    cloud = b"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 1\nHEIGHT 1\n" \
            b"POINTS 1\nDATA ascii\n0 0 1\n"
    page = (FOREIGN_PAGE.replace("TARGET", json.dumps(url)).replace("SCENE", json.dumps(scene.id))
            .replace("OBJECTS", json.dumps(purple(scene))).replace("CLOUD", json.dumps(cloud.decode())))
    (tmp_path / "evil.html").write_text(page)

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def __init__(self, *a, **k):
            super().__init__(*a, directory=str(tmp_path), **k)

        def log_message(self, *args):
            pass

    evil = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Quiet)
    threading.Thread(target=evil.serve_forever, daemon=True).start()
    other = evil.server_address[1]
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS + [
                "--host-resolver-rules=MAP rebind.example 127.0.0.1, MAP other.example 127.0.0.1"])
            try:
                ctx = browser.new_context()
                for origin in [f"http://127.0.0.1:{other}", f"http://other.example:{other}"]:
                    tab = ctx.new_page()
                    tab.goto(f"{origin}/evil.html")
                    tab.wait_for_function("document.body.dataset.done === '1'", timeout=60_000)
                    results = tab.evaluate("window.results")
                    assert "read blocked" in results, results            # the state is not readable
                    assert all(r.startswith("json blocked") for r in results if r.startswith("json")), results
                    assert any(r.startswith("sent") for r in results), results  # the attack did go out
                # DNS rebinding: the server's own page under a foreign name is refused
                tab = ctx.new_page()
                resp = tab.goto(f"http://rebind.example:{port}/")
                assert resp.status == 421 and "host name" in tab.content()
                resp = tab.goto(f"http://rebind.example:{port}/api/state")
                assert resp.status == 421 and "models_dir" not in tab.content()
            finally:
                browser.close()
    finally:
        evil.shutdown()
    after = get_json(url + "api/state")
    for key in ["lessons", "taught_words", "scenes", "classifiers", "words"]:
        assert after[key] == before[key], key
    assert (sorted(p.name for p in models.iterdir()) if models.exists() else []) == saved_before
    assert "stolen" not in saved_before
