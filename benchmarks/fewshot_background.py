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
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import cli_parser  # noqa: E402
from fewshot_generative import colour_case, judge, lesson_xy, linear, simulation_arguments  # noqa: E402
from fewshot_teaching import toys_data, validation_draw  # noqa: E402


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
    from gal_ppl.learning import fewshot  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.learning.laplace import DT, channel_prior, class_balanced, fit_empirical_bayes  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    root, data = toys_data(args)
    weights = [float(v) for v in args.weights.split(",") if v]
    means: dict[float, list[float]] = collections.defaultdict(list)
    for attr in [a for a in args.attributes.split(",") if a]:
        c = colour_case(root, data, attr, args)
        bank, ch, bg, blocks, kn = c["bank"], c["ch"], c["bg"], c["blocks"], c["known"]
        with torch.no_grad():
            pk = torch.sigmoid(bg @ torch.stack([bank.weight[k].double() for k in kn]).T
                               + torch.stack([bank.bias[k].double() for k in kn]))
        unclaimed = bg[(pk < 0.5).all(1)]
        prior = channel_prior(bank, ch)
        if args.prior_mean:   # a prior mean from the known classifiers: beta times their mean weights
            prior.mean[:-1] = args.prior_mean * torch.stack([bank.weight[k].detach().double() for k in kn]).mean(0)
        for w_bg in weights:
            right = total = 0
            errors: collections.Counter = collections.Counter()
            kept = []
            for d in range(args.draws):
                lessons, val = validation_draw(data, c["split"], c["pool"], attr, c["n"], d, args.judge)
                x, y = lesson_xy(data, bank, ch, lessons, attr)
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
                right += judge(data, bank, ch, val, attr, linear(post.mean), errors)
                total += len(val)
            means[w_bg].append(100.0 * right / total)
            print(f"{attr:>8} W {w_bg:5g}: {100.0 * right / total:5.1f}% exactly right; {np.mean(kept):5.0f} "
                  f"background negatives of {len(bg)}; errors {dict(errors)}", flush=True)
    for w_bg, ms in means.items():
        print(f"mean, W {w_bg:g} ({args.background}): {np.mean(ms):.1f}%")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    simulation_arguments(ap, draws=4)
    ap.add_argument("--background", choices=("all", "far", "clusters"), default="all")
    ap.add_argument("--weights", default="0,3,10,30", help="total weights W of the background negatives")
    ap.add_argument("--radius", type=float, default=1.5)
    ap.add_argument("--clusters", type=int, default=8)
    ap.add_argument("--prior-mean", type=float, default=0.0,
                    help="beta: the new classifier's prior mean beta times the known classifiers' mean weights")
    main(ap.parse_args())
