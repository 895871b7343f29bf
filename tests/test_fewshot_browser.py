"""The teaching page shows what it believes (issue 23, item 5), in a real headless Chromium:
a new colour (blue, which the default model does not know) taught in three lessons by
clicking; after each lesson the page lists the competing readings of "glorp" with their
probabilities and a chart of how they moved; after the third the new colour's reading leads,
and the word selects exactly the blue objects of a scene it was never taught on; "ask me" over
any scene, asked from a taught scene, shows the scene it proposes and takes the answer there.

Skipped, as tests/test_serve_browser.py is, when playwright or chromium is missing; it uses
that module's ``gal serve`` subprocess fixture.
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


from serve_data import UNSEEN  # noqa: E402
from test_serve_browser import (  # noqa: E402, F401
    ARGS,
    CHROMIUM,
    open_teaching_page,
    pytestmark,
    server,
    sync_playwright,
)

LESSONS = ("s001", "s005", "s006")     # the lessons of tests/test_fewshot.py's new colour


def blue(scene) -> list[str]:
    return [o.id for o in scene.objects if o.attributes.get("color") == "blue"]


def test_the_page_shows_the_competing_readings_of_a_new_colour(server):  # noqa: F811 (the fixture)
    url, data = server
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=ARGS)
        try:
            page, errors, do, show, click_objects = open_teaching_page(browser, url, timeout_ms=120_000)
            for k, sid in enumerate(LESSONS, 1):
                show(sid)
                click_objects(sid, blue(data.scene(sid)))
                do(lambda: page.click("#teach-btn"))
                assert page.text_content("#lesson-count") == str(k), page.text_content("#message")
                rows = page.locator("#readings-table tbody tr")
                assert rows.count() >= 2                     # competing readings, not one
                ps = [float(rows.nth(i).get_attribute("data-p")) for i in range(rows.count())]
                assert ps == sorted(ps, reverse=True) and abs(sum(ps) - 1.0) < 0.05 and sum(ps) <= 1.0 + 1e-9
                lines = page.locator("#readings-chart polyline")
                assert lines.count() >= 1
                assert all(lines.nth(i).get_attribute("data-points") == str(k) for i in range(lines.count()))
            top = page.locator("#readings-table tbody tr").first
            assert top.get_attribute("data-form") == "λx.color(x,NEW0)", top.get_attribute("data-form")
            assert float(top.get_attribute("data-p")) > 0.5

            # the word in a scene it was never taught on
            show(UNSEEN)
            do(lambda: page.click("#look-btn"))
            assert page.get_attribute("#selected-ids", "data-ids") == ",".join(blue(data.scene(UNSEEN)))

            # "ask me" over any scene, from a taught scene (every answer of it known): the page
            # shows the scene the model proposes, and the truthful answer is a lesson there
            show(LESSONS[-1])
            page.check("#ask-any-scene")
            do(lambda: page.click("#ask-btn"))
            asked_scene = page.get_attribute("#question", "data-scene")
            asked = page.get_attribute("#question", "data-object")
            assert asked_scene not in LESSONS and page.input_value("#scene-select") == asked_scene
            assert page.is_visible("#question") and asked in data.scene(asked_scene).object_ids
            assert page.text_content("#question-text").startswith(f"In scene {asked_scene}: ")
            yes = asked in blue(data.scene(asked_scene))
            do(lambda: page.click("#answer-yes" if yes else "#answer-no"))
            assert page.text_content("#lesson-count") == str(len(LESSONS) + 1), page.text_content("#message")

            # undo takes the last lesson's point off the chart
            do(lambda: page.click("#undo-btn"))
            assert page.is_hidden("#lesson")
            assert errors == [], errors
        finally:
            browser.close()
