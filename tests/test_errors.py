"""gal_ppl.errors.accepts: the yes/no of a ``supports`` method from the call that would refuse."""

import pytest

from gal_ppl.errors import DataError, GalError, accepts


def _refuse(exc: Exception):
    def check():
        raise exc
    return check


def test_accepts_is_false_on_the_refusal_only():
    assert accepts(lambda: 1, GalError)
    assert not accepts(_refuse(DataError("bad")), GalError)          # a subclass is the refusal too
    assert not accepts(_refuse(KeyError("k")), (GalError, KeyError))  # a tuple of refusals
    with pytest.raises(ZeroDivisionError):                            # any other error propagates
        accepts(lambda: 1 / 0, GalError)
