"""The loading checks made cheaper for ``gal demo``'s serial start (docs/experiments.md, section
(75)): the control-character check by a regular expression says what the character loop said,
and the size ceilings read from the environment once per value still follow a changed variable."""

from __future__ import annotations

import random

import pytest

from gal_ppl.data import limits as L
from gal_ppl.data.schema import _controls
from gal_ppl.errors import GalError


def _controls_by_loop(s: str, allow: str = "") -> bool:
    """The check as it was: every character looked at."""
    return any((ord(c) < 32 or ord(c) == 127 or 0xD800 <= ord(c) < 0xE000) and c not in allow for c in s)


def test_the_control_character_check_is_the_character_loop():
    rng = random.Random(0)
    alphabet = ["a", " ", "é", "\t", "\n", "\r", "\x00", "\x1f", "\x7f", "\x80", "\ud800", "\udfff",
                "\ue000", "\U0001f600", "z"]
    strings = ["", "plain", "tab\there", "\ud83d"] + [
        "".join(rng.choice(alphabet) for _ in range(rng.randint(0, 8))) for _ in range(3000)]
    for s in strings:
        for allow in ("", "\t", "\t\n", "\n\r\t", "\x00"):
            assert _controls(s, allow) == _controls_by_loop(s, allow), (s, allow)


def test_the_ceilings_follow_the_environment_after_a_remembered_read(monkeypatch):
    monkeypatch.delenv("GAL_MAX_POINTS", raising=False)
    default = L.get_limits().max_points
    assert L.get_limits() is L.get_limits()   # one reading while the environment stays
    monkeypatch.setenv("GAL_MAX_POINTS", "1234")
    assert L.get_limits().max_points == 1234
    monkeypatch.setenv("GAL_MAX_POINTS", "not a number")
    for _ in range(2):   # a bad value is refused at every read, not remembered
        with pytest.raises(GalError, match="GAL_MAX_POINTS"):
            L.get_limits()
    monkeypatch.delenv("GAL_MAX_POINTS")
    assert L.get_limits().max_points == default


def test_a_shared_logical_form_is_checked_once_and_a_bad_one_still_named_on_its_line(tmp_path, monkeypatch):
    from gal_ppl.data import io
    from gal_ppl.data.model import Example, Scene, SceneObject
    from gal_ppl.errors import DataError

    scene = Scene(id="s0", objects=[SceneObject(id="o0")])
    good = "λx.color(x,red)"
    numbered = [(i + 1, Example(id=f"e{i}", scene="s0", sentence="the red one", target=("o0",), logical_form=good))
                for i in range(5)]
    checked = []
    real = io.check_logical_form
    monkeypatch.setattr(io, "check_logical_form", lambda ex, *a: (checked.append(ex.id), real(ex, *a)))
    out = io.validate_examples(numbered, {"s0": scene}, {"red": "color"}, tmp_path / "examples.jsonl")
    assert [e.id for e in out] == ["e0", "e1", "e2", "e3", "e4"] and checked == ["e0"]
    bad = numbered + [(6, Example(id="e5", scene="s0", sentence="the blue one", target=("o0",),
                                  logical_form="λx.color(x,blue)"))]
    with pytest.raises(DataError, match="unknown constant") as info:
        io.validate_examples(bad, {"s0": scene}, {"red": "color"}, tmp_path / "examples.jsonl")
    assert ":6" in str(info.value)
