"""A generative size principle for a new colour: a tight Gaussian around the positives (validation only).

The discriminative refit of a new colour (:class:`gal_ppl.learning.fewshot.ClassifierMStep`)
draws its boundary far too wide when the new colour's neighbour is unknown too (orange takes red,
purple takes blue): three lessons rarely show that neighbour as a negative. Xu & Tenenbaum's
size principle, in feature space: a new word's extension is a *tight* class, a Gaussian
around its positives with the spread the known kinds have among themselves (the pooled
within-class covariance ``Σ_w`` of the known classifiers' exemplars), and an object of the
model's own bootstrap scenes far from it under ``Σ_w`` is evidence against the word. This
measures, on the VALIDATION split of ``benchmarks/fewshot_diagnose.py`` (lesson draws of seeds
100, 101, ...; judged on training scenes that were not lessons, by exact set; the new
classifier alone with the lessons' hard labels, as ``fewshot_background.py`` does), the
variants (``--variants``):

- ``refit``: the page's refit (reproduces ``fewshot_background.py --weights 0``);
- ``gauss``: the generative rule itself, positive iff ``d²(x) = (z − μ₊)ᵀ Σ_w⁻¹ (z − μ₊) < τ``
  in the summary space ``z`` (not linear in the features, so not a classifier the bank can
  hold; the figure says what the rule could give);
- ``far``: the page's refit plus the bootstrap objects with ``d² > τ`` as negatives of total
  weight ``--weight`` (:mod:`gal_ppl.learning.generative`, the page's candidate);
- ``soft``: the same with every bootstrap object a negative of weight ``σ((d² − τ)/2)``;
- ``mix``: every bootstrap object with its responsibility of the new word's component in
  :func:`gal_ppl.learning.generative.anchored_mixture` as a soft label, total weight ``--weight``
  (what the page does with a model's background); ``mixnear``: the same labels with the weight
  ``--weight`` spread as ``exp(−d²/(2 near τ))``, ``d²`` to the positives in the tight class's
  metric (on the objects near the word); ``oracleshown``: ``mixshown``'s weights with the background's
  true labels; ``mixq``: only the mixture, the number of
  background objects it labels wrongly per draw; ``mixshown``: the page's (``mix`` with each
  object's weight ``(--weight + --shown-weight c_i) / n``, ``c_i`` its share of the free kinds a
  lesson left unpointed, :func:`gal_ppl.learning.generative.shown_kinds`); ``oracle``: the background's true labels (the
  ceiling of a refit with that background).

``τ`` is the ``--quantile`` of the known exemplars' own ``d²`` to their class means (each known
kind is as tight as the new one is assumed to be). The summary space (``--space``): ``lab`` (the
mean and spread of L*a*b*, 6 of the 64 colour features), ``pca`` (the ``--pca`` leading principal
components of the standardised bootstrap objects) or ``full`` (all 64).

    .venv/bin/python benchmarks/fewshot_generative.py --draws 6 --variants refit,gauss,far --space lab

The mixture's options (``--free``, a count or several counts for the BIC's choice,
``--cov-prior``, ``--new-prior``, ``--merge``) are :func:`gal_ppl.learning.generative.anchored_mixture`'s.
"""

from __future__ import annotations

import collections
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import cli_parser  # noqa: E402
from fewshot_teaching import (  # noqa: E402
    COLOURS,
    eligible_scenes,
    extension,
    model_for,
    toys_data,
    validation_draw,
)


def simulation_arguments(ap, draws):
    """The options of the validation simulations (this script and ``fewshot_background.py``)."""
    ap.add_argument("--scenes", type=int, default=142, help="toys scenes to render (the default benchmark's)")
    ap.add_argument("--out", default=None, help="cache folder for data and models (shared by the few-shot benchmarks)")
    ap.add_argument("--attributes", default=",".join(COLOURS))
    ap.add_argument("--draws", type=int, default=draws)
    ap.add_argument("--judge", type=int, default=25, help="validation scenes judged per draw")
    ap.add_argument("--colour-lessons", type=int, default=3)
    ap.add_argument("--shape-lessons", type=int, default=5)


def feats(scene, ch):
    """The raw ``ch`` features of a scene's objects, ``(n, D)`` float64."""
    import torch  # noqa: PLC0415  torch off the --help path

    return torch.tensor(np.stack([np.asarray(o.features[ch], dtype=np.float64) for o in scene.objects]))


def colour_case(root, data, attr, args):
    """What the validation simulations need for held-out ``attr``: the model bootstrapped
    without it (``bank``), its split, channel, lesson pool and number of lessons, the bootstrap
    scenes' objects (``bg``, standardised, unique rows) with their true kinds (``bg_kind``, for
    diagnosis only), the known classifiers of the channel (``known``) and the standardised
    exemplars of those that have them (``blocks``)."""
    import torch  # noqa: PLC0415  torch off the --help path

    from gal_ppl.experiments.splits import INITIAL, paper_split  # noqa: PLC0415  torch/gal_ppl off the --help path
    from gal_ppl.learning.lesson_state import standardised_features  # noqa: PLC0415  torch/gal_ppl off the --help path

    known = tuple(k for k in INITIAL if k != attr)
    split = paper_split(data, seed=0, initial=known)
    bank = model_for(root, data, 0, known).bank
    ch = data.attributes[attr]
    init_scenes = sorted({e.scene for e in split.init})
    rows = {}
    for sid in init_scenes:
        for o, r in zip(data.scene(sid).objects, standardised_features(bank, ch, feats(data.scene(sid), ch))):
            kinds = [a for a in data.attributes if data.attributes[a] == ch and o.has(a)]
            rows[tuple(r.tolist())] = ",".join(kinds) or "-"
    bg = torch.unique(torch.tensor(list(rows), dtype=torch.float64), dim=0)
    kn = [c for c in bank.names if bank.channel_of[c] == ch]
    return {"n": args.colour_lessons if attr in COLOURS else args.shape_lessons, "split": split, "bank": bank,
            "ch": ch, "pool": eligible_scenes(data, split.train_scenes, attr, known), "bg": bg,
            "bg_kind": [rows[tuple(r.tolist())] for r in bg], "known": kn,
            "blocks": [standardised_features(bank, ch, bank.exemplars_[c]) for c in kn if c in bank.exemplars_],
            "block_names": [c for c in kn if c in bank.exemplars_]}


def lesson_xy(data, bank, ch, lessons, attr):
    """The lessons' objects, standardised, and their hard labels (pointed at: 1)."""
    import torch  # noqa: PLC0415  torch off the --help path

    from gal_ppl.learning.lesson_state import standardised_features  # noqa: PLC0415  torch/gal_ppl off the --help path

    x = torch.cat([standardised_features(bank, ch, feats(data.scene(s), ch)) for s in lessons])
    y = torch.tensor([1.0 if o.has(attr) else 0.0 for s in lessons for o in data.scene(s).objects],
                     dtype=torch.float64)
    return x, y


def judge(data, bank, ch, scenes, attr, predict, errors):
    """Scenes of ``scenes`` whose selection ``predict(standardised features) -> bools`` is exactly
    ``attr``'s objects; each wrong object counted in ``errors`` by its true kinds."""
    from gal_ppl.learning.lesson_state import standardised_features  # noqa: PLC0415  torch/gal_ppl off the --help path

    right = 0
    for sid in scenes:
        sc = data.scene(sid)
        yes = predict(standardised_features(bank, ch, feats(sc, ch)))
        mine = frozenset(o.id for o, ai in zip(sc.objects, yes) if bool(ai))
        truth = extension(sc, attr)
        right += mine == truth
        for o in sc.objects:
            if (o.id in mine) != (o.id in truth):
                kinds = ",".join(a for a in data.attributes if data.attributes[a] == ch and o.has(a)) or "-"
                errors[("FP " if o.id in mine else "FN ") + kinds] += 1
    return right


def linear(theta):
    """``predict`` of :func:`judge` for a linear classifier ``θ = (w, b)``."""
    return lambda xv: xv @ theta[:-1] + theta[-1] > 0


def known_claims(bank, names, rows):
    """Whether each known classifier of ``names`` fires (``P > 0.5``) on each standardised row."""
    import torch  # noqa: PLC0415  torch off the --help path

    w = torch.stack([bank.weight[c].detach().double().reshape(-1) for c in names], 1)
    b = torch.stack([bank.bias[c].detach().double().reshape(()) for c in names])
    return rows @ w + b > 0


def mixture(gen, args, space, x, y, blocks, bg, claim=None, full=False):
    import torch  # noqa: PLC0415  torch off the --help path

    free = [int(f) for f in str(args.free).split(",")]
    claims = None
    if args.claims and claim is not None:
        claims = known_claims(claim[0], claim[1], torch.cat([bg, x]))
    opts = dict(shrink=args.shrink, fix_new=args.fix_new, restarts=args.restarts, cov_prior=args.cov_prior,
                new_prior=args.new_prior, merge=args.merge, claims=claims, seed_negatives=args.seed_negatives,
                new_scale=args.new_scale)
    if full:   # every component's responsibilities (one free count only)
        return gen.mixture_fit(space, x, y, blocks, bg, free=free[0], full=True, **opts)[0]
    return gen.anchored_mixture(space, x, y, blocks, bg, free=free[0] if len(free) == 1 else free, **opts)


def background_rows(gen, args, var, space, tight, x, y, blocks, bg, bg_kind, attr, draw, claim=None):
    """The background's labels and weights in the refit of variant ``var`` (None: not in it)."""
    import torch  # noqa: PLC0415  torch off the --help path

    dt = torch.float64
    flat = torch.full((len(bg),), args.weight / len(bg), dtype=dt)
    if var == "oracle":   # the background's true labels: the ceiling of this way of fitting
        return torch.tensor([float(attr in k.split(",")) for k in bg_kind], dtype=dt), flat
    if var == "mixnear":   # the mixture's labels, the weight on the objects near the positives
        r = mixture(gen, args, space, x, y, blocks, bg, claim)
        k = torch.exp(-0.5 * tight.distance2(bg) / (args.near * tight.threshold))
        return r.clamp(0, 1), args.weight * k / k.sum()
    if var in ("mixshown", "oracleshown"):   # more weight on kinds a lesson showed as negatives
        resp = mixture(gen, args, space, x, y, blocks, bg, claim, full=True)
        if var == "oracleshown":   # the same weights, the background's true labels (diagnosis)
            resp = resp.clone()
            resp[:len(bg), 0] = torch.tensor([float(attr in k.split(",")) for k in bg_kind], dtype=dt)
        nf = int(str(args.free).split(",")[0])
        shown = gen.shown_kinds(resp, len(bg), y, nf)
        if args.shown_count:   # the expected count of the lessons' negatives of each kind, not the chance of one
            shown = resp[:len(bg), 1:1 + nf] @ resp[len(bg):][y <= 0.5, 1:1 + nf].sum(0)
        unshown = resp[:len(bg), 1:1 + nf].sum(1) - shown   # free kinds no lesson showed (the word's own split?)
        if args.kind_weight:   # a shown free kind weighs like a known kind's exemplars: E s_k over its members
            rk = resp[:len(bg), 1:1 + nf]
            sk = 1.0 - torch.prod(1.0 - resp[len(bg):][y <= 0.5, 1:1 + nf].clamp(0, 1), 0)
            per = rk * (args.kind_weight * sk / rk.sum(0).clamp_min(1e-9))
            r0 = resp[:len(bg), 0].clamp(0, 1)
            return r0, (args.weight / len(bg) + per.sum(1)) * gen_confidence(r0, args.confidence)
        base = args.weight * (1.0 - (1.0 - args.unshown_weight) * unshown)
        r0 = resp[:len(bg), 0].clamp(0, 1)
        return r0, (base + args.shown_weight * shown) * gen_confidence(r0, args.confidence) / len(bg)
    if var == "mix":
        r = mixture(gen, args, space, x, y, blocks, bg, claim)
        if args.mix_report:
            per = collections.defaultdict(list)
            for k, ri in zip(bg_kind, r.tolist()):
                per[k].append(ri)
            print(f"    {attr} draw {draw}: P(word) of the background by kind "
                  + ", ".join(f"{k} {np.mean(v):.2f}" for k, v in sorted(per.items())))
        if args.neg_weight is not None:   # the objects the mixture calls negatives weigh --neg-weight in all
            flat = torch.where(r < 0.5, args.neg_weight, args.weight).to(dt) / len(bg)
        return (r.clamp(0, 1) if not args.hard else (r > 0.5).to(dt)), flat
    if var in ("far", "soft"):
        wneg = tight.negative_weights(bg, soft=var == "soft")
        if float(wneg.sum()) > 0:
            return torch.zeros(len(bg), dtype=dt), (args.weight * wneg / max(1.0, float((wneg > 0).sum()))
                                                    if var == "far" else args.weight * wneg / len(bg))
    return None


def gen_confidence(r, power):
    """``(1 − H(r))^power``, ``H`` the binary entropy in bits of each soft label (0: all 1)."""
    import torch  # noqa: PLC0415  torch off the --help path

    if not power:
        return torch.ones_like(r)
    rc = r.clamp(1e-12, 1 - 1e-12)
    h = -(rc * rc.log2() + (1 - rc) * (1 - rc).log2())
    return (1.0 - h).clamp_min(0) ** power


def refit(gen, bank, ch, bg, prior, x, y, s, space=None):
    """The new classifier's ``θ`` by :func:`~gal_ppl.learning.laplace.fit_empirical_bayes`; with
    ``space`` (a summary of identity columns, e.g. ``hue``) its weights only on those columns
    (the prior's rows and columns of the others dropped: the weights there fixed at 0)."""
    import torch  # noqa: PLC0415  torch off the --help path

    from gal_ppl.learning.laplace import GaussianPrior, fit_empirical_bayes  # noqa: PLC0415  off --help's path

    if not space:
        return fit_empirical_bayes(x, y, prior, weights=s)[0].mean
    basis = gen.summary_space(bank, ch, bg, space).basis
    cols = [int(i) for i in basis.argmax(0)] + [basis.shape[0]]
    sub = GaussianPrior(prior.mean[cols], prior.precision[cols][:, cols])
    post = fit_empirical_bayes(x @ basis, y, sub, weights=s)[0]
    return torch.cat([basis @ post.mean[:-1], post.mean[-1:]])


def main(args) -> None:
    import torch  # noqa: PLC0415  torch off the --help path

    torch.set_num_threads(1)
    from gal_ppl.learning import fewshot  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.learning import generative as gen  # noqa: PLC0415  torch/gal_ppl off the script's --help path
    from gal_ppl.learning.laplace import DT, channel_prior, class_balanced  # noqa: PLC0415  torch/gal_ppl off the script's --help path

    root, data = toys_data(args)
    variants = [v for v in args.variants.split(",") if v]
    if args.balance is not None:
        fewshot.POSITIVE_BALANCE = args.balance
    if args.exclusivity is not None:
        fewshot.EXCLUSIVITY = args.exclusivity
    means: dict[str, list[float]] = collections.defaultdict(list)
    for attr in [a for a in args.attributes.split(",") if a]:
        c = colour_case(root, data, attr, args)
        bank, ch, bg, blocks = c["bank"], c["ch"], c["bg"], c["blocks"]
        space = gen.summary_space(bank, ch, bg, args.space, args.pca)
        prior = channel_prior(bank, ch)
        for var in variants:
            right = total = 0
            errors: collections.Counter = collections.Counter()
            for d in range(args.draws):
                lessons, val = validation_draw(data, c["split"], c["pool"], attr, c["n"], d, args.judge)
                x, y = lesson_xy(data, bank, ch, lessons, attr)
                claim = (bank, c["block_names"])
                tight = gen.TightClass.fit(space, x, y, blocks, shrink=args.shrink, quantile=args.quantile)
                if var == "mixq":   # the mixture's labels of the background alone, against the truth
                    r = mixture(gen, args, space, x, y, blocks, bg, claim)
                    right += int(((r > 0.5) != torch.tensor([attr in k.split(",") for k in c["bg_kind"]])).sum())
                    total += 1
                    continue
                if var == "gauss":
                    right += judge(data, bank, ch, val, attr, tight.inside, errors)
                    total += len(val)
                    continue
                xs, ys = [x, *blocks], [y, torch.zeros(sum(len(b) for b in blocks), dtype=DT)]
                lw = torch.ones_like(y)
                if args.lesson_neg_weight != 1.0:   # the lessons' unpointed objects no known classifier claims
                    free_neg = (y <= 0.5) & ~gen.known_claims(bank, c["block_names"], x).any(1)
                    lw = torch.where(free_neg, args.lesson_neg_weight, 1.0).to(DT)
                ws = [lw, *[torch.full((len(b),), fewshot.EXCLUSIVITY / len(b), dtype=DT) for b in blocks]]
                rows = background_rows(gen, args, var, space, tight, x, y, blocks, bg, c["bg_kind"], attr, d, claim)
                if rows is not None:
                    xs.append(bg)
                    ys.append(rows[0])
                    ws.append(rows[1])
                xx, yy, ss = class_balanced(torch.cat(xs), torch.cat(ys), fewshot.POSITIVE_BALANCE,
                                            positives=float(y.sum()), weights=torch.cat(ws))
                if args.bg_positive is not None and rows is not None:
                    # the background's positive part at --bg-positive times its share (not the balance's f)
                    n_bg, r_bg, s_bg = len(bg), rows[0], rows[1]
                    u, v = args.bg_positive * s_bg * r_bg, s_bg * (1 - r_bg)
                    yy = torch.cat([yy[:-n_bg], u / (u + v).clamp_min(1e-300)])
                    ss = torch.cat([ss[:-n_bg], u + v])
                theta = refit(gen, bank, ch, bg, prior, xx, yy, ss, args.refit_space)
                got = judge(data, bank, ch, val, attr, linear(theta), errors)
                right += got
                total += len(val)
                if args.per_draw:
                    wrong = ""
                    if var in ("mix", "mixnear"):
                        truth = torch.tensor([attr in k.split(",") for k in c["bg_kind"]])
                        r = mixture(gen, args, space, x, y, blocks, bg, claim)
                        wrong = f", {int(((r > 0.5) != truth).sum())} background objects mislabelled"
                    print(f"    {attr} {var} draw {d}: {got}/{len(val)} scenes{wrong}", flush=True)
            means[var].append(100.0 * right / total if var != "mixq" else right / total)
            if var == "mixq":
                print(f"{attr:>8} {var:>6}: {right / total:5.1f} background objects mislabelled a draw", flush=True)
            else:
                print(f"{attr:>8} {var:>6}: {100.0 * right / total:5.1f}% exactly right; errors {dict(errors)}",
                      flush=True)
    for var, ms in means.items():
        print(f"mean {var} (space {args.space}, quantile {args.quantile:g}, weight {args.weight:g}, "
              f"shrink {args.shrink:g}): {np.mean(ms):.1f}%")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    simulation_arguments(ap, draws=6)
    ap.add_argument("--variants", default="refit,gauss,far")
    ap.add_argument("--space", choices=("lab", "hue", "abhue", "huelab", "pca", "full", "circ", "huecirc"),
                    default="lab")
    ap.add_argument("--pca", type=int, default=8, help="principal components of --space pca")
    ap.add_argument("--quantile", type=float, default=0.99)
    ap.add_argument("--shrink", type=float, default=0.1)
    ap.add_argument("--free", default="3", help="mix: components for kinds with no word; several (2,3,4,5): "
                    "the count of largest BIC per fit")
    ap.add_argument("--fix-new", action="store_true", help="mix: the word's component stays at the positives")
    ap.add_argument("--restarts", type=int, default=1, help="mix: EM restarts, the likeliest kept")
    ap.add_argument("--new-prior", type=float, default=0.0,
                    help="mix, without --fix-new: the word's mean anchored at the positives by this many objects")
    ap.add_argument("--merge", type=float, default=0.0,
                    help="mix: free components nearer the word than this times the closest known pair merge into it")
    ap.add_argument("--cov-prior", type=float, default=None,
                    help="mix: fit the shared covariance too, Σ_w its prior worth this many objects")
    ap.add_argument("--claims", action="store_true", help="mix: an object a known classifier fires on is that "
                    "known kind's, one none fires on the word's or a free kind's (anchored_mixture's claims)")
    ap.add_argument("--seed-negatives", action="store_true", help="mix: free components start at the lessons' "
                    "negatives no known kind explains (anchored_mixture's seed_negatives)")
    ap.add_argument("--neg-weight", type=float, default=None, help="mix: the total weight of the background "
                    "objects the mixture labels negative (P(word) < 0.5; default --weight)")
    ap.add_argument("--shown-weight", type=float, default=30.0, help="mixshown: the weight a background object "
                    "of a kind the lessons showed as a negative adds (x its share, / the background's size)")
    ap.add_argument("--lesson-neg-weight", type=float, default=1.0, help="the weight of each lesson object "
                    "left unpointed that no known classifier fires on")
    ap.add_argument("--unshown-weight", type=float, default=1.0, help="mixshown: the share of --weight kept by "
                    "a background object of a free kind no lesson showed as a negative")
    ap.add_argument("--bg-positive", type=float, default=None, help="the background's positive part weighs "
                    "this times its share, outside the class balance (default: inside it)")
    ap.add_argument("--shown-count", action="store_true", help="mixshown: a kind's weight by its expected "
                    "number of lesson negatives instead of the chance of one")
    ap.add_argument("--kind-weight", type=float, default=0.0, help="mixshown: each free kind a lesson showed "
                    "as a negative weighs this times the chance it was shown, spread over its members")
    ap.add_argument("--confidence", type=float, default=0.0, help="mixshown: each background object's weight "
                    "times (1 − H(r))^this, H the binary entropy of its label (0: off)")
    ap.add_argument("--mix-report", action="store_true", help="mix: the background's P(word) by true kind")
    ap.add_argument("--exclusivity", type=float, default=None, help="the known exemplars' weight as negatives "
                    "(fewshot.EXCLUSIVITY)")
    ap.add_argument("--balance", type=float, default=None, help="the positives' share (fewshot.POSITIVE_BALANCE)")
    ap.add_argument("--near", type=float, default=1.0,
                    help="mixnear: a background object's weight ∝ exp(−d²/(2 near τ)), d² to the positives")
    ap.add_argument("--per-draw", action="store_true", help="each draw's scenes right (and the mixture's mislabelled)")
    ap.add_argument("--hard", action="store_true", help="mix: the responsibilities rounded to labels")
    ap.add_argument("--new-scale", type=float, default=1.0, help="mix: the word's component's covariance "
                    "this times the known kinds' (below 1: tighter)")
    ap.add_argument("--refit-space", default=None,
                    choices=("hue", "abhue", "lab", "huelab", "abhuem", "abhuelm", "abhuec"),
                    help="the refit's weights only on these colour features (the rest fixed at 0)")
    ap.add_argument("--weight", type=float, default=10.0, help="total weight of the far background negatives")
    main(ap.parse_args())
