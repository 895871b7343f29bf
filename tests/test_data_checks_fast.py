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
