"""Generative stories of the joint model as Pyro programs (Matuszek et al. 2012, eq. 1).

- :class:`JointStory`: ``z`` and every classifier output ``w[o, c]`` explicit and
  enumerated; a chain of auxiliary bits keeps the cost linear in the number of classifiers.
- :class:`CollapsedStory`: ``w`` summed out analytically, only ``z`` enumerated.
- :class:`RelationalStory`: forms that couple objects (∃, relations): every atom a site,
  ∃ as OR-chains; exact, exponential in the atoms a quantifier shares between objects.
- :class:`Story`: the base class for writing your own (e.g. noisy pointing, by overriding
  :meth:`Story.agreement`); the per-beam precomputation they share lives in
  :mod:`gal_ppl.grounding` (Pyro-free) and is re-exported here.

Pyro is imported only when a story runs.
"""

if __name__ != "gal_ppl.models":  # the folder installed as gal_ppl.models: a second name would load a second copy
    raise ImportError(f"import this package as gal_ppl.models, not as {__name__!r}: under two names its modules "
                      "would load twice, as two module objects with separate state")

from gal_ppl.errors import GalError
from gal_ppl.grounding import (
    CompiledBeam,
    UnsupportedForm,
    compile_beam,
    deterministic_agreement,
    log_truth,
    object_log_likelihood,
)
from gal_ppl.models.base import Story
from gal_ppl.models.collapsed import CollapsedStory
from gal_ppl.models.joint import JointStory
from gal_ppl.models.relational import RelationalStory

__all__ = [
    "STORIES",
    "CollapsedStory",
    "CompiledBeam",
    "JointStory",
    "RelationalStory",
    "Story",
    "UnsupportedForm",
    "compile_beam",
    "deterministic_agreement",
    "get_story",
    "log_truth",
    "object_log_likelihood",
]

STORIES = {"joint": JointStory, "collapsed": CollapsedStory, "relational": RelationalStory}


def get_story(story: str | Story | type[Story] = "joint") -> Story:
    """A story by name (``"joint"``, ``"collapsed"``, ``"relational"``) or the given :class:`Story` object/class."""
    if isinstance(story, str):
        try:
            return STORIES[story]()
        except KeyError:
            raise GalError(f"unknown story {story!r}; known: {', '.join(STORIES)}") from None
    if isinstance(story, type):
        return story()
    if not callable(getattr(story, "model", None)):
        raise GalError(f"{story!r} is not a story: it has no model(problem)")
    return story
