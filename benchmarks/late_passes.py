"""What the paper protocol's passes after pass ``--after`` add: each parameter group frozen in turn.

Issue 23 wants the protocol's Joint F1 within 0.01 of its final after pass 2; under the cheap
candidates the later passes still add 0.01-0.02. This script says which parameters' later steps
(or the split-merge move after pass 3) that gain comes from. It plans the protocol as ``gal
experiment paper`` does (``benchmarks/vision_schedule_curves.py``'s ``protocol_trains`` on the
split of ``--seed``: the same supervised start, training tasks and learner seeds), and runs
every joint run in this process under :class:`~gal_ppl.learning.refit_mstep.RefitSGD`
(``--refit SPEC`` as there; ``--refit`` alone: ``--mstep refit``'s settings; ``0`` as the passes,
e.g. ``0:1:5:0.25``: no refit, FreshSGD's step) once per ``--freeze`` setting: a comma-separated
set of groups whose gradients are zeroed from pass ``--after + 1`` on (their values stay those of
pass ``--after``):

    newlex   θ's entries of the new words' lexemes and their template items (FreshSGD's ``S``)
    oldlex   the rest of θ (the supervised lexicon's weights)
    new      the new classifiers (the bank's ``NEW*`` rows)
    known    the known classifiers
    merge    not a group: the split-merge move after pass 3 left out (``split_merge`` off)
    none     nothing frozen (the candidate itself)

A group whose freezing takes the final down to pass ``--after``'s level is where the late gain
is. Two changes of θ_S's step can be tried beside it: ``--momentum μ`` (heavy-ball SGD on θ_S,
``v ← μ v + g``, the step then FreshSGD's on ``v``) and ``--extrapolate ω`` (RefitSGD's
``extrapolate``: at the end of pass 2, before its refit, θ_S moved ``ω`` times its pass-2 change
further, over-relaxed EM; 0: not, the settings before ``REFIT_EXTRAPOLATE``), and ``--anchor-known
λ`` puts the supervised start's classifiers (of ``--anchor-channels``, default every channel)
under :class:`~gal_ppl.learning.anchored_mstep.AnchoredSGD` with strength ``λ`` from the first
pass on (the paper's step pulled back toward the supervised fit; ``inf``: fixed); ``--replay ρ``
puts them under :class:`~gal_ppl.learning.label_gradient_mstep.LabelGradientSGD` instead, their supervised
labels (the objects of the supervised start's scenes) counted ``ρ`` times per pass; ``--carry``
is RefitSGD's ``carry`` (pass 2's refits E-step pass 1's lessons not yet seen again too);
``--relax-at 2`` takes ``--extrapolate``'s step at pass 2's end alone when the refits go on past it;
``--rebind PASSES`` applies :func:`~gal_ppl.learning.allocation.rebind_words` (each channel's new
words re-bound to its new constants by their targets) at those passes' ends, after the refit
(θ_S as the move left it is then what ``--extrapolate``'s next step starts from); the moves are
in the JSON line's ``rebind``. Prints one JSON
line per setting: the mean curve over the runs, its final, pass 2's shortfall and each run's
pass 2 and final. Validation splits only (``--seed 1``, 2, 3).

    .venv/bin/python benchmarks/late_passes.py --data DIR --seed 3 --runs 10 --refit --freeze none new known,new
"""

from __future__ import annotations

import json
import statistics
import tempfile
import time
from pathlib import Path

import torch
from vision_schedule_curves import protocol_parser, protocol_trains, refit

from gal_ppl.bootstrap import classifier_training_set, supervised_examples
from gal_ppl.experiments import tasks
from gal_ppl.experiments.splits import INITIAL, paper_split
from gal_ppl.joint import JointModel
from gal_ppl.learning import OnlineEM
from gal_ppl.learning.allocation import rebind_words
from gal_ppl.learning.anchored_mstep import AnchoredSGD
from gal_ppl.learning.fresh_mstep import is_fresh_classifier
from gal_ppl.learning.label_gradient_mstep import LabelGradientSGD
from gal_ppl.learning.refit_mstep import RefitSGD
from gal_ppl.params import PARSER_PARAM, channel_of_param

GROUPS = ("newlex", "oldlex", "new", "known", "merge", "none")


class FrozenLate(RefitSGD):
    """RefitSGD whose gradients of the groups ``freeze`` are zeroed once ``after`` passes are done
    (SGD without momentum or decay: a zero gradient leaves the parameter where it is)."""

    def __init__(self, freeze: frozenset[str], after: int, momentum: float = 0.0,
                 relax_at: tuple[int, ...] | None = None, **kwargs):
        super().__init__(**kwargs)
        self.freeze, self.after, self.momentum, self.relax_at = freeze, after, momentum, relax_at
        self._velocity: torch.Tensor | None = None

    def _over_relax(self, k):
        """With ``relax_at``: the over-relaxed step only at the ends of those passes (1-based);
        at the other refit passes θ_S is only recorded (a step of 0)."""
        if self.relax_at is None or k + 1 in self.relax_at or self.extrapolate is None:
            return super()._over_relax(k)
        omega, self.extrapolate = self.extrapolate, 0.0
        try:
            super()._over_relax(k)
        finally:
            self.extrapolate = omega

    def _heavy_ball(self, params):
        """With ``momentum = μ``: θ_S's gradient replaced by ``v ← μ v + g`` (heavy-ball SGD)."""
        g = params.get(PARSER_PARAM)
        if g is None or g.grad is None:
            return
        idx = self.lexeme_index()
        if not idx.numel():
            return
        gi = g.grad[idx]
        if self._velocity is None or self._velocity.shape != gi.shape:
            self._velocity = torch.zeros_like(gi)
        self._velocity.mul_(self.momentum).add_(gi)
        g.grad[idx] = self._velocity

    def update(self, params, records, t, n):
        if self.momentum:
            with torch.no_grad():
                self._heavy_ball(params)
        if self.passes_done >= self.after and self.freeze:
            with torch.no_grad():
                for name, p in params.items():
                    g = p.grad
                    if g is None:
                        continue
                    if name == PARSER_PARAM:
                        idx = self.lexeme_index()
                        keep = torch.ones(g.shape[0], dtype=torch.bool)
                        if idx.numel():
                            keep[idx] = False
                        if "newlex" in self.freeze:
                            g[~keep] = 0.0
                        if "oldlex" in self.freeze:
                            g[keep] = 0.0
                        continue
                    stacked = channel_of_param(name)
                    if stacked is None:
                        raise RuntimeError(f"late_passes: a parameter handed on its own: {name}")
                    new = self._fresh_rows(stacked[0])
                    mask = torch.zeros(g.shape[0], dtype=torch.bool)
                    mask[new] = True
                    if "new" in self.freeze:
                        g[mask] = 0.0
                    if "known" in self.freeze:
                        g[~mask] = 0.0
        super().update(params, records, t, n)


def _learner(kwargs: dict, freeze: frozenset[str], after: int, momentum: float = 0.0,
             anchor: tuple[list[str], float] | None = None, replay: tuple[dict, float] | None = None,
             relax_at: tuple[int, ...] | None = None, rebind: tuple | None = None):
    """``anchor = (classifiers, λ)``: those under AnchoredSGD(λ), ahead of the late M-step;
    ``replay = (labelled, weight)``: LabelGradientSGD(labelled, weight) there instead;
    ``rebind = (passes, data, examples, moves)``: rebind_words at those passes' ends (before
    the curve's evaluation), each pass's records appended to the list ``moves``."""
    def make(*args, msteps=None, callback=None, **kw):
        late = FrozenLate(freeze, after, momentum, relax_at, **kwargs)
        front = [] if anchor is None else [AnchoredSGD(anchor[0], anchor[1])]
        front += [] if replay is None else [LabelGradientSGD(replay[0], replay[1])]
        learner: OnlineEM | None = None

        def cb(k, model, stats):
            if rebind is not None and k + 1 in rebind[0]:
                assert learner is not None
                done = rebind_words(model, rebind[1], rebind[2], learner.new_words_.get("new_constants", []))
                rebind[3].append({"pass": k + 1, "moves": done})
                if done and late._theta_s is not None:     # the extrapolation starts after the move
                    late._theta_s = model.parser.weights.detach()[late.lexeme_index()].clone()
            if callback is not None:
                callback(k, model, stats)
        learner = OnlineEM(*args, msteps=[*(msteps or []), *front, late], callback=cb, **kw)
        return learner
    return make


def known_classifiers(init_dir: str, channels: list[str] | None) -> list[str]:
    """The supervised start's classifiers (of ``channels``; None: every channel)."""
    bank = JointModel.load(init_dir).bank
    return [n for n in bank.names if not is_fresh_classifier(n)
            and (channels is None or bank.channel_of[n] in channels)]


def supervised_labels(ds, seed: int, names: list[str]) -> dict:
    """The supervised start's labelled sets of ``names`` (not relations) on the split of ``seed``."""
    by_id = {e.id: e for e in ds.examples}
    init = [by_id[e.id] for e in paper_split(ds, seed=seed, initial=INITIAL).init]
    sup = supervised_examples(ds, INITIAL, init)
    return {n: classifier_training_set(ds, sup, n) for n in names if ds.channels.get(ds.attributes[n]) != "pair"}


def groups(text: str) -> frozenset[str]:
    out = frozenset(g for g in text.split(",") if g)
    if not out or not out <= set(GROUPS):
        raise SystemExit(f"--freeze wants comma-separated groups of {', '.join(GROUPS)}, got {text!r}")
    return out - {"none"}


def main(data: str, seed: int, runs: int, passes: int, after: int, kwargs: dict,
         settings: list[frozenset[str]], momentum: float = 0.0, anchor: float | None = None,
         anchor_channels: list[str] | None = None, replay: float | None = None,
         relax_at: tuple[int, ...] | None = None, rebind: tuple[int, ...] | None = None) -> None:
    with tempfile.TemporaryDirectory(prefix="late-passes-") as d:
        ds, trains = protocol_trains(data, seed, runs, passes, Path(d))
        anchored = None if anchor is None else (known_classifiers(trains[0]["init_dir"], anchor_channels), anchor)
        replayed = None
        if replay is not None:
            labelled = supervised_labels(ds, seed, known_classifiers(trains[0]["init_dir"], anchor_channels))
            per_example = statistics.mean(len(y) for _, y in labelled.values()) / len(trains[0]["train_ids"])
            replayed = (labelled, replay * per_example)
        original = tasks.OnlineEM
        try:
            for freeze in settings:
                todo = [dict(t, split_merge=False) if "merge" in freeze else t for t in trains]
                t0 = time.process_time()
                outs, moves = [], []
                for t in todo:
                    ids = set(t["train_ids"])
                    rb = None if rebind is None else (rebind, ds, [e for e in ds.examples if e.id in ids], [])
                    tasks.OnlineEM = _learner(kwargs, freeze - {"merge"}, after, momentum, anchored, replayed,
                                              relax_at, rb)
                    outs.append(tasks.run_task(t))
                    moves.append(None if rb is None else rb[3])
                cs = [[p["f1"] for p in o["curve"]] for o in outs]
                mean = [statistics.mean(p) for p in zip(*cs, strict=True)]
                print(json.dumps({"freeze": sorted(freeze) or ["none"], "after": after, "seed": seed,
                                  "momentum": momentum,
                                  **({} if anchored is None else {"anchor": {"classifiers": anchored[0],
                                                                             "strength": anchor}}),
                                  **({} if replayed is None else {"replay": {"classifiers": sorted(replayed[0]),
                                                                             "passes": replay,
                                                                             "weight": round(replayed[1], 4)}}),
                                  "refit": {k: (list(v) if isinstance(v, tuple) else v) for k, v in kwargs.items()},
                                  "mean": [round(m, 3) for m in mean], "final": round(mean[-1], 3),
                                  "pass2_short": round(mean[-1] - mean[1], 3),
                                  "cpu_seconds": round(time.process_time() - t0, 1),
                                  **({} if rebind is None else {"rebind": moves}),
                                  "runs_pass2_final": [[round(c[1], 3), round(c[-1], 3)] for c in cs]}), flush=True)
        finally:
            tasks.OnlineEM = original


if __name__ == "__main__":
    p = protocol_parser(__doc__)
    p.add_argument("--refit", type=refit, nargs="?", const={}, default={},
                   metavar="PASSES[:SCALE[:LB:CB[...]]]",
                   help="RefitSGD's settings (benchmarks/vision_schedule_curves.py --refit; "
                        "default: --mstep refit's; passes 0: no refit)")
    p.add_argument("--after", type=int, default=2, help="the pass after which the groups are frozen (default 2)")
    p.add_argument("--momentum", type=float, default=0.0, help="heavy-ball momentum on θ_S (default 0)")
    p.add_argument("--extrapolate", type=float, default=None, metavar="W",
                   help="RefitSGD's extrapolate (default REFIT_EXTRAPOLATE; 0: none)")
    p.add_argument("--anchor-known", type=float, default=None, metavar="λ",
                   help="the supervised start's classifiers under AnchoredSGD(λ) (default: not; inf: fixed)")
    p.add_argument("--anchor-channels", default=None,
                   help="with --anchor-known or --replay: only the classifiers of these comma-separated channels")
    p.add_argument("--replay", type=float, default=None, metavar="ρ",
                   help="the supervised start's classifiers under LabelGradientSGD, labels counted ρ times a pass")
    p.add_argument("--relax-at", default=None, metavar="PASSES",
                   help="with --extrapolate: the over-relaxed step only at these comma-separated passes' ends")
    p.add_argument("--carry", action="store_true",
                   help="RefitSGD(carry=True): a refit pass's rounds also E-step the pass before's lessons")
    p.add_argument("--rebind", default=None, metavar="PASSES",
                   help="rebind_words at these comma-separated passes' ends (default: not)")
    p.add_argument("--freeze", type=groups, nargs="+", default=[frozenset()], metavar="GROUPS",
                   help=f"settings, each comma-separated groups of {', '.join(GROUPS)}")
    args = p.parse_args()
    torch.set_num_threads(1)
    kw = dict(args.refit)
    if kw.get("refit_passes") == (0,):
        kw["refit_passes"] = ()
    if args.extrapolate is not None:
        kw["extrapolate"] = args.extrapolate or None
    if args.carry:
        kw["carry"] = True
    main(args.data, args.seed, args.runs, args.passes, args.after, kw, args.freeze, args.momentum,
         args.anchor_known, None if args.anchor_channels is None else args.anchor_channels.split(","), args.replay,
         None if args.relax_at is None else tuple(int(k) for k in args.relax_at.split(",")),
         None if args.rebind is None else tuple(int(k) for k in args.rebind.split(",")))
