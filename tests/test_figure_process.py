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


def _double(x):
    return 2 * x


def _fails(message):
    raise ValueError(message)


class _Unpicklable(Exception):
    def __init__(self, message, *, where):
        super().__init__(message)
        self.where = where

    def __reduce__(self):
        raise TypeError("not picklable")


def _fails_unpicklable():
    raise _Unpicklable("bad", where="here")


def test_a_first_job_is_answered_before_the_figures_and_they_stay_the_same_bytes(tmp_path):
    drawing = FigureProcess(first=(_double, (21,)))
    six = drawing.submit(figures.write_all, figures.drawn_from(RES), tmp_path, None, {"figure6"})
    assert drawing.has_first
    assert drawing.first_result() == 42
    with pytest.raises(GalError, match="no first job"):
        drawing.first_result()   # answered once
    drawing.shutdown()
    assert six.result() == {"figure6": "figure6.png"}
    here = tmp_path / "here"
    here.mkdir()
    figures.write_all(RES, here)
    assert (here / "figure6.png").read_bytes() == (tmp_path / "figure6.png").read_bytes()


def test_a_first_jobs_error_comes_back_and_an_unread_answer_is_skipped(tmp_path):
    drawing = FigureProcess(first=(_fails, ("no data",)))
    with pytest.raises(ValueError, match="no data"):
        drawing.first_result()
    drawing.shutdown()
    drawing = FigureProcess(first=(_fails_unpicklable, ()))
    with pytest.raises(GalError, match="could not be sent back"):
        drawing.first_result()
    drawing.shutdown()
    drawing = FigureProcess(first=(_double, (1,)))   # never read: the figures' answers are still theirs
    six = drawing.submit(figures.write_all, figures.drawn_from(RES), tmp_path, None, {"figure6"})
    drawing.shutdown()
    assert six.result() == {"figure6": "figure6.png"}
    assert not FigureProcess().has_first


def _same(a, b) -> bool:
    """Deep equality of plain data: containers, numpy arrays (dtype, shape, bytes), objects by
    their fields."""
    import dataclasses

    import numpy as np

    if type(a) is not type(b):
        return False
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()
    if isinstance(a, dict):
        return list(a) == list(b) and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, (set, frozenset)):
        return a == b
    if dataclasses.is_dataclass(a) or hasattr(a, "__dict__"):
        fields = vars(a) if hasattr(a, "__dict__") else {f.name: getattr(a, f.name) for f in dataclasses.fields(a)}
        other = vars(b) if hasattr(b, "__dict__") else {f.name: getattr(b, f.name) for f in dataclasses.fields(b)}
        return _same(fields, other)
    return a == b


@pytest.fixture(scope="module")
def small_toys(tmp_path_factory):
    from gal_ppl.synth.benchmark import generate_benchmark

    return generate_benchmark(tmp_path_factory.mktemp("bench") / "toys", scenes=6, seed=0, progress=False)


def test_the_data_set_read_by_the_figure_process_is_the_one_read_here(small_toys, tmp_path):
    import pickle
    import sys

    import numpy as np

    from gal_ppl.experiments.paper import PaperConfig, _dataset, load_featurised, reads_data

    cfg = PaperConfig(data=str(small_toys))
    here = load_featurised(cfg.data, cfg.extractor, False)   # featurised (and cached) here first
    drawing = figure_drawing(2, None, load=(cfg.data, cfg.extractor, False))
    try:
        assert reads_data(drawing) == sys.platform.startswith("linux")
        there = _dataset(cfg, drawing, False)
    finally:
        drawing.shutdown()
    assert "torch._dynamo" in sys.modules   # imported meanwhile, for the workers to inherit
    # the same values, field by field (not the same pickle: a string two fields share here may be
    # two equal strings there)
    assert _same(there, here)
    changed = pickle.loads(pickle.dumps(here))
    obj = next(iter(changed.scenes.values())).objects[0]
    ch = next(iter(obj.features))
    obj.features[ch] = np.nextafter(np.asarray(obj.features[ch]), np.inf)   # one ulp off
    assert _same(pickle.loads(pickle.dumps(here)), here) and not _same(there, changed)
    assert not reads_data(figure_drawing(1, None, load=(cfg.data, cfg.extractor, False)))


def test_a_data_set_the_figure_process_cannot_read_raises_this_process_error(tmp_path):
    from gal_ppl.experiments.paper import PaperConfig, _dataset, load_featurised

    cfg = PaperConfig(data=str(tmp_path / "missing"))
    with pytest.raises(GalError) as here:
        load_featurised(cfg.data, cfg.extractor, False)
    drawing = figure_drawing(2, None, load=(cfg.data, cfg.extractor, False))
    try:
        with pytest.raises(type(here.value), match=str(here.value)[:30]):
            _dataset(cfg, drawing, False)
    finally:
        drawing.shutdown()
