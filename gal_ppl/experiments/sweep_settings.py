"""What a sweep point is and what it reports: the settings a point may give (with their
defaults) and the measures scored per point, shared by the sweep runner
(:mod:`gal_ppl.experiments.sweep`) and its tables and plots
(:mod:`gal_ppl.experiments.sweep_report`)."""

from __future__ import annotations

from typing import Any

__all__ = ["MEASURES", "SETTINGS"]

#: Every setting a point may give, with its default.
SETTINGS: dict[str, Any] = {"data": None, "extractor": "fast", "inference": "exact", "options": {},
                            "beam": 10, "parser_passes": 10, "passes": 10, "learning_rate": 0.1,
                            "decay": 1e-5, "new_per_channel": 3, "split_seed": 0}
#: The measures of every task and point (micro, on the test examples).
MEASURES = ("precision", "recall", "f1")
