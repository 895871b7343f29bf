"""The compiled chart core (``gal_ppl/ccg/_chart_core.c``), built by ``pip install`` beside the
metadata of ``pyproject.toml``. ``optional=True``: without a C compiler the install still
succeeds and the parser runs its pure-Python chart (the same beams; see gal_ppl/ccg/chart_core.py)."""

from setuptools import Extension, setup

setup(ext_modules=[Extension("gal_ppl.ccg._chart_core", ["gal_ppl/ccg/_chart_core.c"], optional=True, libraries=["m"],
                             extra_compile_args=["-O2", "-std=c99", "-fno-fast-math", "-ffp-contract=off"])])
