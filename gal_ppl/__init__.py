"""gal-ppl: grounded attribute learning as a probabilistic program.

An implementation of Matuszek, FitzGerald, Zettlemoyer, Bo and Fox, "A Joint Model of
Language and Perception for Grounded Attribute Learning" (ICML 2012):

    P(G | x, O) = sum_z sum_w P(z | x) P(w | O) P(G | z, w)

`gal_ppl` itself holds everything that is not Pyro: scenes and datasets (`gal_ppl.data`),
the synthetic benchmark (`gal_ppl.synth`), perception (`gal_ppl.perception`), logical forms
(`gal_ppl.logic`), the CCG parser (`gal_ppl.ccg`), evaluation and the command line. The Pyro
programs live in `gal_ppl.models` and the inference strategies and learner in
`gal_ppl.inference`.

Importing this package is cheap: submodules are imported on first use.
"""

__version__ = "0.1.0"

from gal_ppl.errors import DataError, GalError  # noqa: E402  (light, no heavy deps)

__all__ = ["DataError", "GalError", "__version__"]
