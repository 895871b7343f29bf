"""The undo snapshot (``gal_ppl.serve.lessons.snapshot``): a deep copy of the model less its
memo tables, which start empty. A lesson undone must leave the page exactly where it was: the
same look, lexemes and question, byte for byte, as before the lesson, and as a full deep copy."""

from __future__ import annotations

import copy
import json

import pytest
import torch

pytest.importorskip("starlette")

from serve_data import LESSONS, SENTENCE, UNSEEN, data, purple, session, toys  # noqa: E402, F401

from gal_ppl.serve.lessons import SNAPSHOT_EMPTY, snapshot  # noqa: E402

KNOWN = "these are the yellow objects"


def page(session) -> str:
    """What the page shows of the model: looks of a new and a known sentence on every lesson
    scene and the unseen one, the new word's lexemes and the question asked, as JSON bytes."""
    out = {f"{s} | {sid}": session.look(s, sid) for s in (SENTENCE, KNOWN) for sid in LESSONS + [UNSEEN]}
    out["lexemes"] = session.lexemes(SENTENCE)
    out["ask"] = session.ask(SENTENCE, UNSEEN)
    return json.dumps(out, sort_keys=True)


def test_a_lesson_undone_gives_the_page_back_byte_for_byte(session, data):  # noqa: F811
    session.teach(SENTENCE, LESSONS[0], purple(data.scene(LESSONS[0])))
    before = page(session)
    full = copy.deepcopy(session.model)          # the old snapshot: everything copied
    session.teach(SENTENCE, LESSONS[1], purple(data.scene(LESSONS[1])))
    assert page(session) != before               # the lesson changed what the page shows
    session.undo()
    assert page(session) == before
    session.model = full
    assert page(session) == before
    session.undo()                               # and the first lesson, with its new word
    assert "glorp" not in session.model.parser.known_words()


def test_the_snapshot_is_independent_and_starts_its_memo_tables_empty(session, data):  # noqa: F811
    model = session.model
    session.look(KNOWN, UNSEEN)                  # fill the memo tables
    snap = snapshot(model)
    for owner, names in SNAPSHOT_EMPTY.items():
        for name in names:
            table = getattr(getattr(model, owner), name)
            copied = getattr(getattr(snap, owner), name)
            assert copied is not table and type(copied) is type(table) and not copied
    assert any(getattr(model.bank, n) for n in SNAPSHOT_EMPTY["bank"])
    w = [p.detach().clone() for p in snap.bank.parameters()]
    session.teach(SENTENCE, LESSONS[0], purple(data.scene(LESSONS[0])))   # steps the model, not the copy
    assert all(torch.equal(a, p) for a, p in zip(w, snap.bank.parameters()))
    assert "glorp" not in snap.parser.known_words() and "glorp" in model.parser.known_words()
