"""The paper protocol's learning curve under another SGD schedule, without changing a default.

Plans the protocol as ``gal experiment paper`` does (``experiments.paper.plan`` on the split of
``--seed``: the same supervised start, the same ``joint-run*`` training tasks and learner
seeds), runs the supervised start once and then every joint run in this process with
``OnlineEM``'s ``learning_rate`` and ``decay`` (``α_t = α_0 / (1 + c·t)``, ``t`` the examples
seen) replaced by each ``--schedule ALPHA0:C``. Prints, per schedule, one JSON line: the mean
Joint F1 curve over the runs (the test examples of the split after each pass), its final, the
first pass within 0.01 of the final, the CPU seconds of the runs and each run's pass 2 and final. With the default
schedule (``0.1:1e-5``) the curves are the protocol's own. ``--fresh LB:CB`` runs instead (at
the default schedule) the M-step :class:`~gal_ppl.learning.fresh_mstep.FreshSGD` with the new
words' lexeme gradients scaled by ``LB`` and the new classifiers' by ``CB`` (after ``--mstep
NAME``'s M-steps, when given: it then owns what they do not); ``--refit
PASSES[:SCALE[:LB:CB[:KNOWN[:ITER[:NEWTON[:EVERY[:TOL[:LEX[:LEXSTEPS[:LEXPASSES]]]]]]]]]]``
:class:`~gal_ppl.learning.refit_mstep.RefitSGD` (the new classifiers refitted at the end of the
comma-separated passes, its prior's variances times ``SCALE``, FreshSGD's factors ``LB:CB``,
default 5:0.25; ``KNOWN``: the known classifiers refitted too, their prior centred on their
weights with the channel prior's variances times ``KNOWN``, empty for not; ``ITER``: rounds of
batch EM on the new classifiers after each refit; ``NEWTON``: Newton steps a refit, a partial
M-step, default ``REFIT_NEWTON_STEPS``; ``EVERY``: a refit with its rounds also after every
``EVERY`` examples of a refit pass; ``TOL``: the rounds stop once one raised the MAP-EM
objective by less than ``TOL`` nats; ``LEX``: the new words' lexemes refitted in each round
with the ridge ``LEX`` by at most ``LEXSTEPS`` L-BFGS iterations (``RefitSGD(lexeme_l2=...)``), at the
comma-separated passes ``LEXPASSES`` only when given; ``PROX``: the whole lexicon (every θ entry
the beams use) refitted there instead, a proximal ridge ``PROX`` toward θ at the refit's start
(``RefitSGD(lexicon_prox=...)``, ``LEX`` then empty);
without ``ITER``, RefitSGD's defaults for both, with
``ITER`` and no ``TOL``, ``ITER`` rounds exactly); ``--restarts K:P`` every run the best of
``K`` EM restarts after ``P`` passes (the protocol's ``--restarts`` and ``--restart-passes``,
the split-merge move then after pass ``P``); ``--mstep NAME`` a named M-step
of ``gal experiment paper --mstep``. Choose on a validation split (``--seed 1``), never on the test seeds.

    .venv/bin/python benchmarks/vision_schedule_curves.py --data DIR --seed 1 --runs 10 --schedule 0.1:1e-5 0.3:1e-5
    .venv/bin/python benchmarks/vision_schedule_curves.py --data DIR --seed 1 --runs 10 --schedule --fresh 4:1 4:4
"""

from __future__ import annotations

import functools
import json
import statistics
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path

import torch
from _common import add_data, cli_parser

from gal_ppl.experiments import paper, tasks
from gal_ppl.learning import OnlineEM
from gal_ppl.learning.fresh_mstep import FreshSGD
from gal_ppl.learning.lexeme_mstep import LexemeMStep
from gal_ppl.learning.refit_mstep import RefitSGD


def schedule(text: str) -> tuple[float, float]:
    """``ALPHA0:C`` as two floats (an argparse type)."""
    try:
        a, c = (float(x) for x in text.split(":"))
    except ValueError:
        raise SystemExit(f"--schedule wants ALPHA0:C (e.g. 0.1:1e-5), got {text!r}") from None
    return a, c


def fresh(text: str) -> tuple[float, ...]:
    """``LB:CB`` or ``LB:CB:LATE`` as floats (an argparse type)."""
    try:
        out = tuple(float(x) for x in text.split(":"))
    except ValueError:
        raise SystemExit(f"--fresh wants LB:CB[:LATE] (e.g. 4:1), got {text!r}") from None
    if len(out) not in (2, 3):
        raise SystemExit(f"--fresh wants LB:CB[:LATE] (e.g. 4:1), got {text!r}")
    return out


def refit(text: str) -> dict:
    """``PASSES[:SCALE[:LB:CB[:KNOWN[:ITER[:NEWTON[:EVERY[:TOL[:LEX[:LEXSTEPS[:LEXPASSES[:PROX]]]]]]]]]]]`` as
    RefitSGD's keyword arguments (an argparse type)."""
    parts = text.split(":")
    try:
        out: dict = {"refit_passes": tuple(int(k) for k in parts[0].split(","))}
        if len(parts) > 1:
            out["prior_scale"] = float(parts[1])
        if len(parts) >= 4:
            out["lexeme_boost"], out["classifier_boost"] = float(parts[2]), float(parts[3])
        if len(parts) >= 5 and parts[4]:
            out["known_scale"] = float(parts[4])
        if len(parts) >= 6 and parts[5]:
            out["iterations"] = int(parts[5])
            out["tol"] = None          # ITER rounds exactly, unless TOL is given
        if len(parts) >= 7 and parts[6]:
            out["newton_steps"] = int(parts[6])
        if len(parts) >= 8 and parts[7]:
            out["refit_every"] = int(parts[7])
        if len(parts) >= 9 and parts[8]:
            out["tol"] = float(parts[8])
        if len(parts) >= 10 and parts[9]:
            out["lexeme_l2"] = float(parts[9])
        if len(parts) >= 11 and parts[10]:
            out["lexeme_steps"] = int(parts[10])
        if len(parts) >= 12 and parts[11]:
            out["lexeme_passes"] = tuple(int(k) for k in parts[11].split(","))
        if len(parts) == 13 and parts[12]:
            out["lexicon_prox"] = float(parts[12])
        if len(parts) in (3,) or len(parts) > 13:
            raise ValueError
    except ValueError:
        raise SystemExit("--refit wants PASSES[:SCALE[:LB:CB[:KNOWN[:ITER[:NEWTON[:EVERY[:TOL[:LEX[:LEXSTEPS"
                         f"[:LEXPASSES[:PROX]]]]]]]]]]]] (e.g. 1,2:1), got {text!r}") from None
    return out


def _refit_learner(kwargs: dict, lexemes: int | None = None):
    """``OnlineEM`` with RefitSGD (after ``--mstep``'s M-steps); ``lexemes = k``: the new
    words' lexemes refitted every ``k`` updates first (LexemeMStep, which then owns θ)."""
    def make(*args, msteps=None, **kw):
        lex = [] if lexemes is None else [LexemeMStep(refit_every=lexemes)]
        return OnlineEM(*args, msteps=[*(msteps or []), *lex, RefitSGD(**kwargs)], **kw)
    return make


def _fresh_learner(boost: tuple[float, ...], examples: int):
    """``OnlineEM`` with FreshSGD; ``LATE`` (a third factor) is the new classifiers' factor
    after the first pass (``examples`` training examples)."""
    late = {} if len(boost) == 2 else {"late_classifier_boost": boost[2], "switch_at": examples}

    def make(*args, msteps=None, **kwargs):   # after --mstep's own M-steps: it owns what they do not
        fresh = FreshSGD(lexeme_boost=boost[0], classifier_boost=boost[1], **late)
        return OnlineEM(*args, msteps=[*(msteps or []), fresh], **kwargs)
    return make


def protocol_trains(data: str, seed: int, runs: int, passes: int, folder: Path, mstep: str | None = None):
    """The protocol's data set and ``joint-run*`` training tasks on the split of ``seed``, after
    running its supervised start into ``folder`` (shared with benchmarks/curve_diagnose.py)."""
    cfg = paper.PaperConfig(data=str(Path(data).absolute()), parts=["figure4"], runs=runs, passes=passes, seed=seed)
    ds = tasks.dataset(cfg.data, cfg.extractor)
    paper.check_config(cfg, ds)
    stage1, stage2, _ = paper.plan(cfg, ds, folder)
    tasks.run_task(dict(stage1[0], eval={}))   # init-main, the joint runs' start
    return ds, [dict(t, keep_rows=False, save_dir=None, mstep=mstep or t.get("mstep"))
                for t in stage2 if t["kind"] == "train"]


def protocol_parser(doc: str | None):
    """The command line both scripts share: ``--data``, ``--seed`` (default 1), ``--runs``, ``--passes``."""
    p = cli_parser(doc)
    add_data(p, required=True)
    p.add_argument("--seed", type=int, default=1, help="split seed (default 1: a validation split)")
    p.add_argument("--runs", type=int, default=10, help="joint runs (default 10)")
    p.add_argument("--passes", type=int, default=10, help="passes (default 10)")
    return p


def curves(data: str, seed: int, runs: int, passes: int, schedules: list[tuple[float, float]],
           boosts: Sequence[tuple[float, ...]] = (), mstep: str | None = None,
           refits: Sequence[dict] = (), lexemes: int | None = None,
           restarts: tuple[int, int] | None = None) -> list[dict]:
    out = []
    with tempfile.TemporaryDirectory(prefix="vision-schedule-") as d:
        _, trains = protocol_trains(data, seed, runs, passes, Path(d), mstep)
        if restarts is not None:       # --restarts K:P, the protocol's --restarts and --restart-passes
            trains = [dict(t, restarts=restarts[0], restart_passes=restarts[1]) for t in trains]
        original = tasks.OnlineEM
        settings = ([({"alpha0": a, "c": c}, functools.partial(OnlineEM, learning_rate=a, decay=c))
                     for a, c in schedules]
                    + [({"fresh": list(b)}, _fresh_learner(b, len(trains[0]["train_ids"]))) for b in boosts]
                    + [({"refit": {k: (list(v) if isinstance(v, tuple) else v) for k, v in r.items()},
                         **({} if lexemes is None else {"lexemes": lexemes})},
                        _refit_learner(r, lexemes)) for r in refits])
        try:
            for setting, learner in settings:
                tasks.OnlineEM = learner
                t0 = time.process_time()
                cs = [[p["f1"] for p in tasks.run_task(t)["curve"]] for t in trains]
                mean = [statistics.mean(p) for p in zip(*cs, strict=True)]
                final = mean[-1]
                out.append({**setting, "mstep": mstep or "sgd", "runs": len(cs), "mean": [round(m, 3) for m in mean],
                            "final": round(final, 3),
                            "first_within_0.01": next(i + 1 for i, m in enumerate(mean) if m >= final - 0.01),
                            "cpu_seconds": round(time.process_time() - t0, 1),
                            "runs_pass2_final": [[round(c[min(1, len(c) - 1)], 3), round(c[-1], 3)] for c in cs]})
                print(json.dumps(out[-1]), flush=True)
        finally:
            tasks.OnlineEM = original
    return out


if __name__ == "__main__":
    p = protocol_parser(__doc__)
    p.add_argument("--schedule", type=schedule, nargs="*", default=[(0.1, 1e-5)], metavar="ALPHA0:C",
                   help="schedules to run (default the paper's 0.1:1e-5; none: only --fresh)")
    p.add_argument("--fresh", type=fresh, nargs="*", default=[], metavar="LB:CB[:LATE]",
                   help="FreshSGD settings to run (lexeme boost : new-classifier boost [: the new "
                        "classifiers' boost after the first pass])")
    p.add_argument("--refit", type=refit, nargs="*", default=[],
                   metavar="PASSES[:SCALE[:LB:CB[:KNOWN[:ITER[:NEWTON[:EVERY[:TOL[:LEX[:LEXSTEPS[:LEXPASSES]]]]]]]]]]",
                   help="RefitSGD settings to run (the passes whose end refits the new classifiers, "
                        "comma-separated [: the prior's scale [: FreshSGD's factors]])")
    p.add_argument("--mstep", default=None, help="the protocol's --mstep for every setting (default: its own)")
    p.add_argument("--restarts", type=lambda v: tuple(int(x) for x in v.split(":")), default=None, metavar="K:P",
                   help="every run the best of K EM restarts after P passes (the protocol's --restarts, "
                        "--restart-passes; the split-merge move then after pass P)")
    p.add_argument("--lexemes", type=int, default=None, metavar="K",
                   help="with --refit: the new words' lexemes refitted every K updates (LexemeMStep)")
    args = p.parse_args()
    torch.set_num_threads(1)
    curves(args.data, args.seed, args.runs, args.passes, args.schedule, args.fresh, args.mstep, args.refit,
           args.lexemes, args.restarts)
