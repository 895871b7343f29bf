"""``gal serve``: teach the model words in the browser and watch it think.

- :mod:`~gal_ppl.serve.session`: :class:`TeachingSession`, the model, its scenes and lessons
  behind one lock (look, teach, undo, reset, save, ask, compare);
- :mod:`~gal_ppl.serve.lessons`: a lesson as online EM steps through the learner;
- :mod:`~gal_ppl.serve.asking`: "ask me", the question of largest expected information gain;
- :mod:`~gal_ppl.serve.asking_pool`: with the M-steps, the answer the page is least sure of (and EPIG);
- :mod:`~gal_ppl.serve.pictures`, :mod:`~gal_ppl.serve.uploads`: scene pictures, uploads;
- :mod:`~gal_ppl.serve.app`: the Starlette app (``create_app``), with the page in ``static/``;
- :mod:`~gal_ppl.serve.defaults`: the default data and bootstrapped model.

See docs/serve.md.
"""

from gal_ppl.serve.session import NotFound, RequestError, TeachingSession

__all__ = ["NotFound", "RequestError", "TeachingSession", "create_app"]


def create_app(*args, **kwargs):
    """:func:`gal_ppl.serve.app.create_app` (imported on use: Starlette loads only then)."""
    from gal_ppl.serve.app import create_app as _create  # noqa: PLC0415  starlette loads only when the app is made

    return _create(*args, **kwargs)
