"""The experiment's drawing process (``gal_ppl.experiments.drawing``): the same figures, the
same bytes, as drawn in this process; a drawing's error comes back to the caller; which runs
draw in a process of their own (docs/experiments.md, section (75))."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import pytest

from gal_ppl.errors import GalError
from gal_ppl.experiments import figures
from gal_ppl.experiments.drawing import FigureProcess
from gal_ppl.experiments.executors import LocalExecutor
from gal_ppl.experiments.paper import figure_drawing

RES = {"paper": {"joint": {"f1": 0.76}},
       "figure6": {"points": [{"init_sentences": n, "joint": {"f1": f}, "language_only": {"f1": f / 3}}
                              for n, f in ((5, 0.4), (20, 0.7), (60, 0.8))]},
       "learning_curve": {"passes": [1, 2], "runs": [[0.5, 0.6], [0.55, 0.65]],
                          "f1": {"mean": [0.525, 0.625], "std": [0.025, 0.025]}}}


def test_the_process_draws_the_bytes_this_process_draws(tmp_path):
    here, there = tmp_path / "here", tmp_path / "there"
    here.mkdir()
    there.mkdir()
    drawing = FigureProcess()
    six = drawing.submit(figures.write_all, figures.drawn_from(RES), there, None, {"figure6"})
    curve = drawing.submit(figures.learning_curve, figures.drawn_from(RES), there / "learning_curve.png")
    drawing.shutdown(wait=True)
    assert six.result() == {"figure6": "figure6.png"}
    assert curve.result() == "learning_curve.png"
    assert figures.write_all(RES, here) == {"figure6": "figure6.png"}
    figures.learning_curve(RES, here / "learning_curve.png")
    for name in ("figure6", "learning_curve"):
        assert (here / f"{name}.png").read_bytes() == (there / f"{name}.png").read_bytes(), name


def test_a_drawing_error_comes_back_and_the_process_goes_on(tmp_path):
    drawing = FigureProcess()
    bad = drawing.submit(figures.figure6, {"paper": {}}, tmp_path / "bad.png")   # no "figure6" part
    good = drawing.submit(figures.figure6, figures.drawn_from(RES), tmp_path / "figure6.png")
    drawing.shutdown()
    with pytest.raises(KeyError):
        bad.result()
    assert good.result() == "figure6.png"
    drawing.shutdown()   # a second time: nothing left to do
    with pytest.raises(GalError, match="shut down"):
        drawing.submit(figures.figure6, RES, tmp_path / "late.png")


def test_a_local_pool_of_several_workers_draws_in_a_process_of_its_own():
    chosen = [figure_drawing(2, None), figure_drawing(1, None), figure_drawing(1, LocalExecutor(2)),
              figure_drawing(2, LocalExecutor(1))]
    try:
        assert [type(d) for d in chosen] == [FigureProcess, ThreadPoolExecutor, FigureProcess, ThreadPoolExecutor]
    finally:
        for d in chosen:
            d.shutdown(wait=True)


def test_drawn_from_keeps_what_the_figures_read_and_nothing_else():
    res = dict(RES, rows={"joint_run0": [{"id": "e1"}] * 1000}, timing={"total_seconds": 1.0})
    assert figures.drawn_from(res) == RES
    assert set(figures.READS) >= {k for k in RES}
