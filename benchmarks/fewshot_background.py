"""The size principle as weak negatives: a new colour's classifier fitted with the bootstrap scenes' objects.

A word names few things, so the objects of the model's own bootstrap scenes (unlabelled for
the new word) could enter a new classifier's fit as weak negatives: a prior over the size of
its extension that would push the boundary off an unknown neighbour colour (orange takes red,
purple takes blue when red and blue are unknown). This measures that on the VALIDATION split
of ``benchmarks/fewshot_diagnose.py`` (lesson draws of seeds 100, 101, ...; judged on training
scenes that were not lessons, by exact set) with the new classifier alone and the lessons' hard
labels: the page's refit (:class:`gal_ppl.learning.fewshot.ClassifierMStep` for a new classifier:
the known exemplars as negatives of weight ``EXCLUSIVITY``, the class balance
``POSITIVE_BALANCE``, the channel prior's scale by the evidence) plus the background objects
as negatives of total weight ``W`` (each ``W / n``, ``n`` the background's size), chosen by
``--background``:

- ``all``: every object of the bootstrap scenes (unique feature rows);
- ``far``: those farther from every lesson positive than ``--radius`` times the largest
  nearest-neighbour distance among the positives (the "reliable negatives" of PU learning);
- ``clusters``: k-means (``--clusters`` k, 5 seeded restarts) over the objects no known
  classifier of the channel claims and the lesson positives; the members of the clusters that
  hold no positive (Xu & Tenenbaum's tightest cluster that contains the examples).

``W = 0`` is the page's refit (its validation figure, 84.3%, is reproduced exactly). Not the
page's path (no parser, no readings): the reading is right for every colour on these draws
(docs/experiments.md), so the classifier alone is what decides.

    .venv/bin/python benchmarks/fewshot_background.py --background all --weights 0,3,10,30
    .venv/bin/python benchmarks/fewshot_background.py --weights 0 --prior-mean 1   # a prior mean, no background
"""

from __future__ import annotations

import collections
import sys
import tempfile
import zlib
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import cli_parser  # noqa: E402
from fewshot_teaching import COLOURS, eligible_scenes, extension, model_for  # noqa: E402


def kmeans(x, k, seed, iters=50):
    """Lloyd's k-means with k-means++ seeding; ``(assignment, inertia)``."""
    import torch  # noqa: PLC0415  torch off the --help path

    g = torch.Generator().manual_seed(seed)
    c = x[torch.randperm(len(x), generator=g)[:1]]
    for _ in range(k - 1):
        d = torch.cdist(x, c).min(1).values ** 2
        c = torch.cat([c, x[torch.multinomial(d / d.sum(), 1, generator=g)]])
    for _ in range(iters):
        a = torch.cdist(x, c).argmin(1)
        c = torch.stack([x[a == j].mean(0) if (a == j).any() else c[j] for j in range(k)])
    return a, float(((x - c[a]) ** 2).sum())


def main(args) -> None:
    import torch  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    torch.set_num_threads(1)
    from gal_ppl.data.io import load_dataset  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.experiments.splits import INITIAL, paper_split  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.learning import fewshot  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.learning.laplace import DT, channel_prior, class_balanced, fit_empirical_bayes  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.learning.lesson_state import _standardised  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.perception import featurize_dataset  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.synth.benchmark import ensure_benchmark  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    root = Path(args.out or Path(tempfile.gettempdir()) / "gal-fewshot-teaching")
    data = featurize_dataset(load_dataset(ensure_benchmark(root / f"toys{args.scenes}", scenes=args.scenes,
                                                           seed=0, progress=False)), progress=False)

    def feats(scene, ch):
        return torch.tensor(np.stack([np.asarray(o.features[ch], dtype=np.float64) for o in scene.objects]))

    weights = [float(v) for v in args.weights.split(",") if v]
    means: dict[float, list[float]] = collections.defaultdict(list)
    for attr in [a for a in args.attributes.split(",") if a]:
        n = args.colour_lessons if attr in COLOURS else args.shape_lessons
        known = tuple(k for k in INITIAL if k != attr)
        split = paper_split(data, seed=0, initial=known)
        bank = model_for(root, data, 0, known).bank
        ch = data.attributes[attr]
        pool = eligible_scenes(data, split.train_scenes, attr, known)
        bg = torch.unique(torch.cat([_standardised(bank, ch, feats(data.scene(s), ch))
                                     for s in sorted({e.scene for e in split.init})]), dim=0)
        kn = [c for c in bank.names if bank.channel_of[c] == ch]
        with torch.no_grad():
            pk = torch.sigmoid(bg @ torch.stack([bank.weight[c].double() for c in kn]).T
                               + torch.stack([bank.bias[c].double() for c in kn]))
        unclaimed = bg[(pk < 0.5).all(1)]
        blocks = [_standardised(bank, ch, bank.exemplars_[c]) for c in kn if c in bank.exemplars_]
        prior = channel_prior(bank, ch)
        if args.prior_mean:   # a prior mean from the known classifiers: beta times their mean weights
            prior.mean[:-1] = args.prior_mean * torch.stack([bank.weight[c].detach().double() for c in kn]).mean(0)
        for w_bg in weights:
            right = total = 0
            errors: collections.Counter = collections.Counter()
            kept = []
            for d in range(args.draws):
                rng = np.random.default_rng([100 + d, zlib.crc32(attr.encode())])
                lessons = [pool[i] for i in sorted(rng.choice(len(pool), size=n, replace=False))]
                val = sorted([s for s in split.train_scenes if s not in lessons],
                             key=lambda s: not extension(data.scene(s), attr))[:args.judge]
                x = torch.cat([_standardised(bank, ch, feats(data.scene(s), ch)) for s in lessons])
                y = torch.tensor([1.0 if o.has(attr) else 0.0 for s in lessons for o in data.scene(s).objects],
                                 dtype=DT)
                positives = x[y > 0.5]
                neg = bg
                if args.background == "far":
                    dpp = torch.cdist(positives, positives).fill_diagonal_(float("inf"))
                    neg = bg[torch.cdist(bg, positives).min(1).values > args.radius * float(dpp.min(1).values.max())]
                elif args.background == "clusters":
                    both = torch.cat([unclaimed, positives])
                    a, _ = min((kmeans(both, args.clusters, s) for s in range(5)), key=lambda t: t[1])
                    marked = set(a[len(unclaimed):].tolist())
                    neg = unclaimed[torch.tensor([int(j) not in marked for j in a[:len(unclaimed)].tolist()])]
                kept.append(len(neg) if w_bg > 0 else 0)
                xs = [x, *blocks] + ([neg] if w_bg > 0 else [])
                ys = [y, torch.zeros(sum(len(b) for b in blocks), dtype=DT)] + (
                    [torch.zeros(len(neg), dtype=DT)] if w_bg > 0 else [])
                ws = [torch.ones_like(y), *[torch.full((len(b),), fewshot.EXCLUSIVITY / len(b), dtype=DT)
                                            for b in blocks]] + ([torch.full((len(neg),), w_bg / len(bg), dtype=DT)]
                                                                 if w_bg > 0 else [])
                xx, yy, ss = class_balanced(torch.cat(xs), torch.cat(ys), fewshot.POSITIVE_BALANCE,
                                            positives=float(y.sum()), weights=torch.cat(ws))
                post, _, _, _ = fit_empirical_bayes(xx, yy, prior, weights=ss)
                for sid in val:
                    sc = data.scene(sid)
                    xa = torch.cat([_standardised(bank, ch, feats(sc, ch)),
                                    torch.ones(len(sc.objects), 1, dtype=DT)], 1)
                    mine = frozenset(o.id for o, ai in zip(sc.objects, xa @ post.mean) if ai > 0)
                    truth = extension(sc, attr)
                    right += mine == truth
                    total += 1
                    for o in sc.objects:
                        if (o.id in mine) != (o.id in truth):
                            kinds = ",".join(a for a in data.attributes if data.attributes[a] == ch and o.has(a)) or "-"
                            errors[("FP " if o.id in mine else "FN ") + kinds] += 1
            means[w_bg].append(100.0 * right / total)
            print(f"{attr:>8} W {w_bg:5g}: {100.0 * right / total:5.1f}% exactly right; {np.mean(kept):5.0f} "
                  f"background negatives of {len(bg)}; errors {dict(errors)}", flush=True)
    for w_bg, ms in means.items():
        print(f"mean, W {w_bg:g} ({args.background}): {np.mean(ms):.1f}%")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    ap.add_argument("--scenes", type=int, default=142, help="toys scenes to render (the default benchmark's)")
    ap.add_argument("--out", default=None, help="cache folder for data and models (shared by the few-shot benchmarks)")
    ap.add_argument("--attributes", default=",".join(COLOURS))
    ap.add_argument("--draws", type=int, default=4)
    ap.add_argument("--judge", type=int, default=25, help="validation scenes judged per draw")
    ap.add_argument("--colour-lessons", type=int, default=3)
    ap.add_argument("--shape-lessons", type=int, default=5)
    ap.add_argument("--background", choices=("all", "far", "clusters"), default="all")
    ap.add_argument("--weights", default="0,3,10,30", help="total weights W of the background negatives")
    ap.add_argument("--radius", type=float, default=1.5)
    ap.add_argument("--clusters", type=int, default=8)
    ap.add_argument("--prior-mean", type=float, default=0.0,
                    help="beta: the new classifier's prior mean beta times the known classifiers' mean weights")
    main(ap.parse_args())
