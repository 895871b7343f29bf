"""Scale of exact inference for forms that couple objects: lifted, conditioning, ProbLog (and MC-SAT).

Sections (each prints its own table; every time is a median of ``--repeats`` posterior calls,
z/w/r marginals included):

1. ``relation``: ``λx.∃y.left_of(x,y) ∧ color(y,red)`` with a small pointed-at set, at 10, 14,
   16, 20, 50, 100 objects. The scene: red logits ``N(-2, 1.5²)``, left_of logits
   ``N(-1 - log|O|, 1)`` (sparser as the scene grows), ``G`` drawn from the model and the seed
   advanced until ``1 <= |G| <= 5`` (said in the table). Columns: ``exact`` (the default
   planner, lifted inclusion-exclusion here), ``exact:method=condition`` (or its cost where it
   refuses), ProbLog 2.3 (``pip install 'gal-ppl[problog]'``; capped at ``--problog-limit``
   seconds, a capped run counts as the cap; missing, "not installed") with its largest
   difference to the exact red marginals, and the ratio ProbLog / exact. ``exact`` is timed as
   wall and process CPU seconds (the CPU figure is the steadier one on a loaded machine; the
   load average is printed), and beside it last round's evaluation of the same expansion (the
   signed inclusion-exclusion sum, autograd included, its first-witness fallback not counted),
   with the ratio, in the same run;
2. ``unsafe``: "the cube left of a red ball" (``λx.shape(x,cube) ∧ ∃y.left_of(x,y) ∧
   color(y,red) ∧ shape(y,ball)``) at 50 objects, first with a trained toys classifier's outputs
   (``--toys``: L2 logistic regression on the default toys benchmark's 80% training scenes,
   ``cube``/``red``/``sphere`` logits of the held-out objects, cached in
   ``--toys-cache``; 50 rows drawn from them per seed, ``ball`` read as ``sphere``), then with
   synthetic confident classifier outputs (toys-like:
   each object's true attributes get logits ``±(6..14)``, 3% of the atoms an uncertain logit
   ``N(0, 1)``) and left_of from positions (logit ``20 (u_b - u_a)``), and the same logits
   x2.5 (``±(15..35)``), each with ``bound_tol`` 1e-9 and 1e-3: the plan, its bound
   ``log(upper/lower)`` and the time;
3. ``chain``: "the block left of the ball behind the red cube" at 20 objects, same outputs;
4. ``model``: ``G`` drawn from the model as :mod:`gal_ppl.grounding.families` draws it (every
   object tends to be pointed at), and what the planner does there;
5. ``--stability``: ``|G| = 20`` against the inclusion-exclusion formula summed in 80-bit
   extended precision (numpy longdouble, with its own rounding bound; the unit tests check that
   oracle against mpmath at 40 digits), the signed float64 sum beside it.

MC-SAT rows: ``--mcsat SPEC ...`` runs each strategy spec (``get_strategy``) on the section-1
problems at 20, 50 and 100 objects and prints its largest z/w marginal error against exact and
its time (the MC-SAT strategies and their defaults are documented in docs/mcsat.md).

Run: ``.venv/bin/python benchmarks/coupled_scale.py [--sizes 10 14 16 20 50 100] [--problog-limit 120]``
"""

from __future__ import annotations

import math
import multiprocessing as mp
import statistics
import time

import torch
from _common import add_seed, cli_parser, load

RELATION = "λx.∃y.left_of(x,y) ∧ color(y,red)"
UNSAFE = "λx.shape(x,cube) ∧ ∃y.left_of(x,y) ∧ color(y,red) ∧ shape(y,ball)"
CHAIN = "λx.shape(x,block) ∧ ∃y.left_of(x,y) ∧ shape(y,ball) ∧ ∃z.behind(y,z) ∧ color(z,red) ∧ shape(z,cube)"


# --------------------------------------------------------------------------- problems

def _draw_target(problem, seed):
    """``G = z(w)`` for a world drawn from ``P(w|O) P(r|O)`` (the beam's first form)."""
    from gal_ppl.grounding.families import draw_target

    return draw_target(problem, seed)


def small_g_problem(m, seed, max_g=5):
    """Section 1's scene (module docstring): ``(problem, seed used)``."""
    from gal_ppl.grounding import GroundingProblem
    from gal_ppl.logic import parse_lf

    for s in range(seed, seed + 1000):
        g = torch.Generator().manual_seed(s)
        logits = -2.0 + 1.5 * torch.randn(m, 1, generator=g, dtype=torch.float64)
        rel = -1.0 - math.log(m) + torch.randn(m, m, 1, generator=g, dtype=torch.float64)
        p = GroundingProblem([parse_lf(RELATION)], torch.zeros(1, dtype=torch.float64), ["red"], logits,
                             [f"o{i}" for i in range(m)], relations=["left_of"], relation_logits=rel)
        p = _draw_target(p, s)
        if 1 <= int(p.target.sum()) <= max_g:
            return p, s
    raise RuntimeError("no seed gave a small G")


def confident_scene(form, m, seed, classifiers, relations):
    """Sections 2-3: toys-like confident classifier outputs
    (:func:`gal_ppl.grounding.families.confident_problem`), G from the model."""
    from gal_ppl.grounding.families import confident_problem

    return confident_problem(form, m, seed, classifiers, relations)


# --------------------------------------------------------------------------- ProbLog

def _problog_program(problem):
    p = torch.sigmoid(problem.logits).tolist()
    pr = torch.sigmoid(problem.relation_logits).tolist()
    ids = problem.object_ids
    lines = [f"{p[o][0]:.17g}::red({oid})." for o, oid in enumerate(ids)]
    lines += [f"{pr[a][b][0]:.17g}::left_of({x},{y})." for a, x in enumerate(ids) for b, y in enumerate(ids) if a != b]
    lines.append("sel(X) :- left_of(X,Y), red(Y).")
    lines += [f"evidence(sel({oid}), {'true' if t else 'false'})." for oid, t in zip(ids, problem.target.tolist())]
    lines += [f"query(red({oid}))." for oid in ids]
    return "\n".join(lines)


def _problog_worker(text, q):
    from problog import get_evaluatable
    from problog.program import PrologString

    t0 = time.perf_counter()
    res = get_evaluatable().create_from(PrologString(text)).evaluate()
    q.put((time.perf_counter() - t0, {str(k): float(v) for k, v in res.items()}))


def problog_available() -> bool:
    try:
        import problog  # noqa: F401
    except ImportError:
        return False
    return True


def problog_run(problem, limit):
    """``(seconds, {query: probability} or None)``; a run past ``limit`` counts as ``limit``."""
    import resource

    q = mp.Queue()
    proc = mp.Process(target=_problog_worker, args=(_problog_program(problem), q))
    t0 = time.perf_counter()
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc.start()
    proc.join(limit)
    capped = proc.is_alive()
    if capped:
        proc.terminate()
        proc.join()
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    problog_run.cpu = (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime)     # the child's CPU seconds
    if capped:
        return limit, None
    if q.empty():
        return time.perf_counter() - t0, None
    return q.get()


# --------------------------------------------------------------------------- timing

def timed(fn, repeats):
    """``(result, median wall seconds)``; :func:`timed_cpu` also gives process CPU seconds."""
    out, wall, _ = timed_cpu(fn, repeats)
    return out, wall


def timed_cpu(fn, repeats):
    out, walls, cpus = None, [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - t0)
        cpus.append(time.process_time() - c0)
    return out, statistics.median(walls), statistics.median(cpus)


def signed_sum_gradient(prob):
    """Last round's evaluation: the signed inclusion-exclusion sum and its autograd gradient
    (log P, estimated relative error); the first-witness fallback it took past 1e-9 not run."""
    from gal_ppl.grounding.lifted_eval import lifted_log_likelihood
    from gal_ppl.grounding.lifted_form import analyse_form

    lg = prob.logits.detach().clone().requires_grad_(True)
    rl = prob.relation_logits.detach().clone().requires_grad_(True)
    v = lifted_log_likelihood(analyse_form(prob.logical_forms[0]), lg, rl, prob.classifiers, prob.relations,
                              prob.target, signed=True)
    torch.autograd.grad(v.log_lower, [lg, rl])
    return float(v.log_lower.detach()), v.rel_error


def _err(a, b):
    return max(float((a.z - b.z).abs().max()), float((a.w - b.w).abs().max()))


def section_relation(args):
    from gal_ppl.inference import UnsupportedProblem, get_strategy

    have_pl = problog_available()
    print(f"\n1. {RELATION}, G from the model with 1 <= |G| <= 5 ({load()})")
    print(f"{'|O|':>4s} {'|G|':>4s} {'exact ms':>9s} {'cpu ms':>7s} {'plan':>20s} {'signed cpu':>10s} "
          f"{'ratio':>6s} {'signed err':>10s} {'condition':>12s} {'problog s':>11s} {'pl cpu s':>9s} {'pl-exact':>9s} "
          f"{'pl/exact':>9s} {'cpu/cpu':>9s}")
    exact_refs = {}
    for m in args.sizes:
        prob, _ = small_g_problem(m, args.seed)
        ex = get_strategy("exact")
        ex.posterior(prob)                       # warm: the form's analysis is cached per process
        ref, t_ex, c_ex = timed_cpu(lambda: ex.posterior(prob), args.repeats)
        (_, err), _, t_sg = timed_cpu(lambda: signed_sum_gradient(prob), args.repeats)
        exact_refs[m] = (prob, ref)
        f = ref.diagnostics["forms"][0]
        plan = f"{f['method']} ({f['expanded_objects']} tracked)"
        cond = get_strategy("exact:method=condition")
        if cond.cost(prob) <= cond.max_cost and m <= 16:
            _, t_c = timed(lambda: cond.posterior(prob), 1)
            ctext = f"{t_c * 1000:.0f} ms"
        else:
            ctext = f"cost {cond.cost(prob):.1e}"
        pl_t, pl_c, agree, ratio, cratio = "not installed", "-", "-", "-", "-"
        if have_pl and m <= args.problog_max:
            t, res = problog_run(prob, args.problog_limit)
            pl_t = f"{t:.2f}" if res is not None else f">{args.problog_limit:.0f} (cap)"
            pl_c = f"{problog_run.cpu:.1f}" + ("" if res is not None else "+")
            if res is not None:
                agree = f"{max(abs(res[f'red({o})'] - float(ref.w[i, 0])) for i, o in enumerate(prob.object_ids)):.1e}"
            ratio = f"{t / t_ex:.3g}x" if res is not None else f">={args.problog_limit / t_ex:.3g}x"
            cratio = f"{problog_run.cpu / c_ex:.3g}x" if res is not None else f">={problog_run.cpu / c_ex:.3g}x"
        elif have_pl:
            pl_t = "skipped"
        print(f"{m:4d} {int(prob.target.sum()):4d} {t_ex * 1000:9.2f} {c_ex * 1000:7.2f} {plan:>20s} "
              f"{t_sg * 1000:10.2f} {t_sg / c_ex:6.2f} {err:10.1e} {ctext:>12s} {pl_t:>11s} {pl_c:>9s} {agree:>9s} "
              f"{ratio:>9s} {cratio:>9s}", flush=True)
    print(f"   ({load()}; 'signed cpu': last round's signed sum with its gradient, CPU ms, 'ratio' to exact's "
          f"CPU; 'signed err' its own rounding estimate: past 1e-9 it fell back to the first-witness expansion, "
          f"not timed here; ProbLog's CPU is its process's, a capped run's CPU until the cap marked +)")
    for spec in args.mcsat:
        print(f"\n   MC-SAT {spec} against exact")
        for m in (20, 50, 100):
            if m not in exact_refs:
                continue
            prob, ref = exact_refs[m]
            try:
                post, t = timed(lambda: get_strategy(spec).posterior(prob), 1)
                print(f"   {m:4d} objects: max z/w error {_err(post, ref):.3f} in {t:.2f} s "
                      f"(converged={post.diagnostics.get('converged')})", flush=True)
            except UnsupportedProblem as exc:
                print(f"   {m:4d} objects: refused ({exc})")


def _plan_line(post):
    f = post.diagnostics["forms"][0]
    rows = f" ({f['rows']} rows)" if f.get("rows") else ""
    return (f"{f['method']}{rows}, expanded {f['expanded_objects']}, bounded {f['bounded_objects']}, "
            f"log(upper/lower) {f['log_bound']:.2g}; rules: {'; '.join(f['rules'])}"
            f"{'; ' + f['note'] if f['note'] else ''}")



def _scaled(problem, scale):
    from gal_ppl.grounding import GroundingProblem

    return GroundingProblem(problem.logical_forms, problem.log_prior, problem.classifiers, problem.logits * scale,
                            problem.object_ids, problem.target, relations=problem.relations,
                            relation_logits=problem.relation_logits)


TOYS_NAMES = ("cube", "red", "sphere")


def toys_logits(cache):
    """A trained toys classifier's logits on held-out objects, ``{"names", "logits", "truth"}``:
    L2 logistic regression (``ClassifierBank``, l2 1e-2, the ``fast`` features) on the segments of
    80% of the default toys benchmark's scenes (seed 0), applied to the other 20%; trained once and
    cached as JSON at ``cache``."""
    from pathlib import Path

    import numpy as np

    from gal_ppl.data.files import atomic_write_json, read_json

    cache = Path(cache).expanduser()
    if cache.exists():
        return read_json(cache)
    from gal_ppl.data import load_dataset
    from gal_ppl.perception import ClassifierBank, featurize_dataset
    from gal_ppl.synth.benchmark import ensure_default_benchmark

    ds = load_dataset(ensure_default_benchmark(progress=False))
    fds = featurize_dataset(ds, "fast", progress=False)
    attributes = dict(ds.attributes)
    ids = sorted(fds.scenes)
    order = np.random.default_rng(0).permutation(len(ids))
    n_train = int(round(0.8 * len(ids)))

    def table(scene_ids):
        objs = [o for sid in scene_ids for o in fds.scenes[sid].objects if o.info.get("gt") is not None]
        return objs, {ch: np.stack([o.features[ch] for o in objs]) for ch in ("color", "shape")}

    tr_objs, tr_x = table([ids[i] for i in order[:n_train]])
    te_objs, te_x = table([ids[i] for i in order[n_train:]])
    bank = ClassifierBank(l2=1e-2)
    bank.fit({a: (tr_x[ch], np.array([o.has(a) for o in tr_objs], float)) for a, ch in attributes.items()},
             channel_of=attributes)
    lg = bank.logits(te_x, list(TOYS_NAMES)).detach().numpy()
    out = {"names": list(TOYS_NAMES), "logits": lg.tolist(),
           "truth": [[bool(o.has(a)) for a in TOYS_NAMES] for o in te_objs]}
    cache.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(cache, out)
    return out


def toys_scene(form, m, seed, table):
    """``m`` objects whose classifier logits are rows of the trained toys outputs (drawn with
    replacement), left_of from random positions (logit ``20 (u_b - u_a)``), G from the model."""
    from gal_ppl.grounding import GroundingProblem
    from gal_ppl.logic import parse_lf

    g = torch.Generator().manual_seed(seed)
    rows = torch.as_tensor(table["logits"], dtype=torch.float64)
    logits = rows[torch.randint(len(rows), (m,), generator=g)]
    u = torch.rand(m, generator=g, dtype=torch.float64)
    rel = (20.0 * (u[None, :] - u[:, None]))[:, :, None]
    p = GroundingProblem([parse_lf(form)], torch.zeros(1, dtype=torch.float64), list(table["names"]), logits,
                         [f"o{i}" for i in range(m)], relations=["left_of"], relation_logits=rel)
    return _draw_target(p, seed)


def _timed_post(spec, prob, repeats):
    """``(posterior, wall, cpu)`` of ``get_strategy(spec).posterior`` (medians), or the refusal."""
    from gal_ppl.inference import UnsupportedProblem, get_strategy

    try:
        return timed_cpu(lambda: get_strategy(spec).posterior(prob), repeats)
    except UnsupportedProblem as exc:
        return exc, math.nan, math.nan


def _unsafe_line(label, spec, prob, repeats):
    post, wall, cpu = _timed_post(spec, prob, repeats)
    g = int(prob.target.sum())
    if isinstance(post, Exception):
        return f"   {label} {spec}: |G| = {g}: refused: {str(post)[:260]}"
    ok = "met" if cpu <= 0.5 and post.diagnostics["forms"][0]["log_bound"] <= 1e-9 else "MISSED"
    return (f"   {label} {spec}: |G| = {g}: {wall * 1000:.0f} ms wall, {cpu * 1000:.0f} ms CPU (target <= 500 ms "
            f"within 1e-9: {ok}); {_plan_line(post)}")


def section_unsafe(args):
    toys_form = UNSAFE.replace("ball", "sphere")
    table = toys_logits(args.toys_cache)
    cube = torch.sigmoid(torch.as_tensor(table["logits"], dtype=torch.float64)[:, 0])
    truth = torch.as_tensor(table["truth"])
    rs = truth[:, 1] & truth[:, 2]
    lg = torch.as_tensor(table["logits"], dtype=torch.float64)
    t = torch.sigmoid(lg[:, 1]) * torch.sigmoid(lg[:, 2])
    print(f"\n2. {toys_form}, 50 objects, a trained toys classifier's outputs ({len(cube)} held-out objects; "
          f"P(cube) of the non-cubes: median {float(cube[~truth[:, 0]].median()):.2g}, max "
          f"{float(cube[~truth[:, 0]].max()):.2g}; P(red ∧ sphere) of the others: median {float(t[~rs].median()):.2g}, "
          f"90% {float(t[~rs].quantile(0.9)):.2g}; {load()})")
    for seed in range(args.seed, args.seed + args.unsafe_seeds):
        prob = toys_scene(toys_form, 50, seed, table)
        pc = torch.sigmoid(prob.logits[:, 0])
        pt = torch.sigmoid(prob.logits[:, 1]) * torch.sigmoid(prob.logits[:, 2])
        unsel = ~prob.target
        x_unc = int(((pc > 1e-9) & (pc < 1 - 1e-9) & unsel).sum())
        y_unc = int(((pt > 1e-9) & (pt < 1 - 1e-9)).sum())
        y_mid = int(((pt > 1e-3) & (pt < 1 - 1e-3)).sum())
        print(f"   seed {seed}: uncertain at 1e-9: {x_unc} unselected cube(x) atoms, {y_unc} red∧sphere(y) rows "
              f"({y_mid} of them in (1e-3, 1 - 1e-3))")
        for spec in ("exact", "exact:bound_tol=1e-3"):
            print(_unsafe_line(f"seed {seed}", spec, prob, args.repeats), flush=True)
    print(f"\n   {UNSAFE}, 50 objects, synthetic confident classifier outputs (x scale: logits multiplied)")
    for seed in range(args.seed, args.seed + 3):
        base = confident_scene(UNSAFE, 50, seed, ["ball", "cube", "red"], ["left_of"])
        for scale in (1.0, 2.5):
            print(_unsafe_line(f"seed {seed} x{scale}", "exact", _scaled(base, scale), args.repeats), flush=True)


def section_chain(args):
    print(f"\n3. {CHAIN}, 20 objects, confident classifier outputs ({load()})")
    for seed in range(args.seed, args.seed + args.chain_seeds):
        prob = confident_scene(CHAIN, 20, seed, ["ball", "block", "cube", "red"], ["behind", "left_of"])
        print(_unsafe_line(f"seed {seed}", "exact", prob, args.repeats), flush=True)
    print("   conditioning on this form: refused from 6 objects (2^42 rows; tests/test_lifted_chain.py checks "
          "conditioning at 4 objects and world enumeration at 3-7)")


def section_model(args):
    from gal_ppl.grounding.families import generate_problem

    print(f"\n4. {RELATION}, G drawn from the model as grounding/families.py draws it ({load()})")
    for m in (20, 50):
        for seed in range(args.seed, args.seed + 2):
            prob = generate_problem("custom", m, seed=seed, forms=[RELATION])
            g = int(prob.target.sum())
            post, wall, cpu = _timed_post("exact", prob, 1)
            if isinstance(post, Exception):
                print(f"   {m} objects seed {seed}, |G| = {g}: refused after the plan: {str(post)[:300]}")
            else:
                print(f"   {m} objects seed {seed}, |G| = {g}: {wall:.2f} s wall, {cpu:.2f} s CPU; {_plan_line(post)}")


def section_stability(args):
    import sys

    from gal_ppl.grounding.lifted_eval import lifted_log_likelihood
    from gal_ppl.grounding.lifted_form import analyse_form

    sys.path.insert(0, ".")
    from tests.test_lifted_dp import _longdouble_reference, _scene

    print(f"\n5. |G| = 20 of 21 objects against inclusion-exclusion in 80-bit precision ({load()})")
    p = _scene(21, 20, 20)
    lf = analyse_form(p.logical_forms[0])
    t0 = time.perf_counter()
    with torch.no_grad():
        v = lifted_log_likelihood(lf, p.logits, p.relation_logits, p.classifiers, p.relations, p.target)
    t_l = time.perf_counter() - t0
    t0 = time.perf_counter()
    with torch.no_grad():
        sg = lifted_log_likelihood(lf, p.logits, p.relation_logits, p.classifiers, p.relations, p.target,
                                   signed=True)
    t_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    ref, bound = _longdouble_reference(p)
    t_r = time.perf_counter() - t0
    print(f"   recursion {float(v.log_lower):.15f} ({t_l:.2f} s, 2^20 states): relative error "
          f"{abs(math.expm1(float(v.log_lower) - ref)):.2e} (its estimate {v.rel_error:.1e})")
    print(f"   signed float64 sum {float(sg.log_lower):.15f} ({t_s:.2f} s): relative error "
          f"{abs(math.expm1(float(sg.log_lower) - ref)):.2e}, condition number {sg.kappa:.3g}, estimate "
          f"{sg.rel_error:.1e}")
    print(f"   longdouble reference {ref:.15f} ({t_r:.2f} s, its own rounding bound {bound:.1e})")


def main(args):
    torch.set_num_threads(1)
    for name in args.sections:
        {"relation": section_relation, "unsafe": section_unsafe, "chain": section_chain,
         "model": section_model}[name](args)
    if args.stability:
        section_stability(args)


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    ap.add_argument("--sections", nargs="+", default=["relation", "unsafe", "chain", "model"],
                    choices=["relation", "unsafe", "chain", "model"])
    ap.add_argument("--sizes", nargs="+", type=int, default=[10, 14, 16, 20, 50, 100])
    add_seed(ap)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--problog-limit", type=float, default=120.0, help="seconds per ProbLog run (the cap)")
    ap.add_argument("--problog-max", type=int, default=16, help="largest |O| given to ProbLog")
    ap.add_argument("--mcsat", nargs="*", default=[], help="MC-SAT strategy specs to compare (section 1)")
    ap.add_argument("--stability", action="store_true", help="also |G| = 20 against extended precision")
    ap.add_argument("--unsafe-seeds", type=int, default=6, help="toys scenes in section 2")
    ap.add_argument("--chain-seeds", type=int, default=4, help="scenes in section 3")
    ap.add_argument("--toys-cache", default="~/.cache/gal-ppl/coupled_scale_toys_logits.json",
                    help="where the trained toys classifier's outputs are cached (section 2)")
    main(ap.parse_args())
