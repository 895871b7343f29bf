"""Two teaching sessions in one process stay apart: Pyro's param store is one namespace per
process, and every model of a session (loaded from the same folder, so under the same names)
is taught in its own scope. The oracle: a session taught alone, with nothing else in between."""

from __future__ import annotations

import pytest

pytest.importorskip("pyro")
pytest.importorskip("starlette")

import torch  # noqa: E402
from serve_data import LESSONS, SENTENCE, UNSEEN, data, purple, toys  # noqa: E402, F401 (fixtures)

OTHER = "these are the zorp objects"   # a second unseen word, taught to the other session


def _not_purple(scene) -> list[str]:
    return [o.id for o in scene.objects if o.attributes.get("color") != "purple"][:2]


def _session(toys, data, tmp_path, name):
    from gal_ppl.joint import JointModel  # noqa: PLC0415  after the skips
    from gal_ppl.serve import TeachingSession  # noqa: PLC0415

    return TeachingSession(JointModel.load(toys[1]), data.scenes, tmp_path / name, lesson_passes=6)


def _state(model) -> list[torch.Tensor]:
    return [model.parser.weights.detach().clone()] + [p.detach().clone() for p in model.bank.parameters()]


def test_two_sessions_teaching_different_words_stay_apart(toys, data, tmp_path):
    alone = _session(toys, data, tmp_path, "alone")
    for sid in LESSONS:
        alone.teach(SENTENCE, sid, purple(data.scene(sid)))
    reference = _state(alone.model), alone.look(SENTENCE, UNSEEN)

    a, b = _session(toys, data, tmp_path, "a"), _session(toys, data, tmp_path, "b")
    for sid in LESSONS:   # interleaved: a lesson of one, then of the other
        a.teach(SENTENCE, sid, purple(data.scene(sid)))
        b.teach(OTHER, sid, _not_purple(data.scene(sid)))
        b.look(SENTENCE, sid)
    got = _state(a.model)
    assert len(got) == len(reference[0])
    for x, y in zip(got, reference[0]):
        assert x.shape == y.shape and torch.equal(x, y)
    look = a.look(SENTENCE, UNSEEN)
    assert look["selected"] == reference[1]["selected"] and look["prob"] == reference[1]["prob"]
    assert "zorp" not in a.model.parser.known_words() and "glorp" in a.model.parser.known_words()
    assert "glorp" not in b.model.parser.known_words() and "zorp" in b.model.parser.known_words()
    # undoing the other session's lessons leaves this one where it was
    for _ in LESSONS:
        b.undo()
    assert all(torch.equal(x, y) for x, y in zip(_state(a.model), got))
    assert a.look(SENTENCE, UNSEEN)["prob"] == look["prob"]
