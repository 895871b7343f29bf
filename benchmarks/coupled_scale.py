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
   difference to the exact red marginals, and the ratio ProbLog / exact;
2. ``unsafe``: "the cube left of a red ball" (``λx.shape(x,cube) ∧ ∃y.left_of(x,y) ∧
   color(y,red) ∧ shape(y,ball)``) at 50 objects with confident classifier outputs (toys-like:
   each object's true attributes get logits ``±(6..14)``, 3% of the atoms an uncertain logit
   ``N(0, 1)``) and left_of from positions (logit ``20 (u_b - u_a)``), and the same logits
   x2.5 (``±(15..35)``), each with ``bound_tol`` 1e-9 and 1e-3: the plan, its bound
   ``log(upper/lower)`` and the time;
3. ``chain``: "the block left of the ball behind the red cube" at 20 objects, same outputs;
4. ``model``: ``G`` drawn from the model as :mod:`gal_ppl.grounding.families` draws it (every
   object tends to be pointed at), and what the planner does there;
5. ``--stability``: ``|G| = 20`` against the formula summed at 40 digits (mpmath; about a
   minute).

MC-SAT rows: ``--mcsat SPEC ...`` runs each strategy spec (``get_strategy``) on the section-1
problems at 20, 50 and 100 objects and prints its largest z/w marginal error against exact and
its time (the MC-SAT strategies and their defaults are documented in docs/mcsat.md).

Run: ``.venv/bin/python benchmarks/coupled_scale.py [--sizes 10 14 16 20 50 100] [--problog-limit 120]``
"""

from __future__ import annotations

import argparse
import math
import multiprocessing as mp
import statistics
import time

import torch

RELATION = "λx.∃y.left_of(x,y) ∧ color(y,red)"
UNSAFE = "λx.shape(x,cube) ∧ ∃y.left_of(x,y) ∧ color(y,red) ∧ shape(y,ball)"
CHAIN = "λx.shape(x,block) ∧ ∃y.left_of(x,y) ∧ shape(y,ball) ∧ ∃z.behind(y,z) ∧ color(z,red) ∧ shape(z,cube)"


# --------------------------------------------------------------------------- problems

def _draw_target(problem, seed):
    """``G = z(w)`` for a world drawn from ``P(w|O) P(r|O)`` (the beam's first form)."""
    from gal_ppl.logic import evaluate

    g = torch.Generator().manual_seed(seed)
    ids = problem.object_ids
    m = len(ids)
    w = torch.rand(problem.logits.shape, generator=g, dtype=torch.float64) < torch.sigmoid(problem.logits)
    truth = {(c, ids[o]): bool(w[o, k]) for o in range(m) for k, c in enumerate(problem.classifiers)}
    if problem.relations:
        r = torch.rand(problem.relation_logits.shape, generator=g, dtype=torch.float64) < torch.sigmoid(
            problem.relation_logits)
        for j, name in enumerate(problem.relations):
            for a in range(m):
                for b in range(m):
                    truth[(name, ids[a], ids[b])] = bool(r[a, b, j]) and a != b
    return problem.with_target(sorted(evaluate(problem.logical_forms[0], ids, truth)))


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
    """Sections 2-3: toys-like confident classifier outputs (module docstring), G from the model."""
    from gal_ppl.grounding import GroundingProblem
    from gal_ppl.logic import parse_lf

    g = torch.Generator().manual_seed(seed)
    k = len(classifiers)
    truth = torch.rand(m, k, generator=g) < 1 / 6
    mag = 6.0 + 8.0 * torch.rand(m, k, generator=g, dtype=torch.float64)
    logits = torch.where(truth, mag, -mag)
    unsure = torch.rand(m, k, generator=g) < 0.03
    logits = torch.where(unsure, torch.randn(m, k, generator=g, dtype=torch.float64), logits)
    u = torch.rand(m, generator=g, dtype=torch.float64)
    v = torch.rand(m, generator=g, dtype=torch.float64)
    rels = []
    for name in relations:
        a, b = (u, u) if name == "left_of" else (v, v)
        rels.append(20.0 * (b[None, :] - a[:, None]))
    p = GroundingProblem([parse_lf(form)], torch.zeros(1, dtype=torch.float64), list(classifiers), logits,
                         [f"o{i}" for i in range(m)], relations=list(relations),
                         relation_logits=torch.stack(rels, -1))
    return _draw_target(p, seed)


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
    q = mp.Queue()
    proc = mp.Process(target=_problog_worker, args=(_problog_program(problem), q))
    t0 = time.perf_counter()
    proc.start()
    proc.join(limit)
    if proc.is_alive():
        proc.terminate()
        proc.join()
        return limit, None
    if q.empty():
        return time.perf_counter() - t0, None
    return q.get()


# --------------------------------------------------------------------------- timing

def timed(fn, repeats):
    out, times = None, []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return out, statistics.median(times)


def _err(a, b):
    return max(float((a.z - b.z).abs().max()), float((a.w - b.w).abs().max()))


def section_relation(args):
    from gal_ppl.inference import UnsupportedProblem, get_strategy

    have_pl = problog_available()
    print(f"\n1. {RELATION}, G from the model with 1 <= |G| <= 5")
    print(f"{'|O|':>4s} {'|G|':>4s} {'exact ms':>9s} {'plan':>26s} {'condition':>12s} {'problog s':>11s} "
          f"{'pl-exact':>9s} {'pl/exact':>9s}")
    exact_refs = {}
    for m in args.sizes:
        prob, _ = small_g_problem(m, args.seed)
        ex = get_strategy("exact")
        ref, t_ex = timed(lambda: ex.posterior(prob), args.repeats)
        exact_refs[m] = (prob, ref)
        f = ref.diagnostics["forms"][0]
        plan = f"{f['method']} ({f['expanded_objects']} expanded)"
        cond = get_strategy("exact:method=condition")
        if cond.cost(prob) <= cond.max_cost and m <= 16:
            _, t_c = timed(lambda: cond.posterior(prob), 1)
            ctext = f"{t_c * 1000:.0f} ms"
        else:
            ctext = f"cost {cond.cost(prob):.1e}"
        pl_t, agree, ratio = "not installed", "-", "-"
        if have_pl and m <= args.problog_max:
            t, res = problog_run(prob, args.problog_limit)
            pl_t = f"{t:.2f}" if res is not None else f">{args.problog_limit:.0f} (cap)"
            if res is not None:
                agree = f"{max(abs(res[f'red({o})'] - float(ref.w[i, 0])) for i, o in enumerate(prob.object_ids)):.1e}"
            ratio = f"{t / t_ex:.3g}x" if res is not None else f">={args.problog_limit / t_ex:.3g}x"
        elif have_pl:
            pl_t = "skipped"
        print(f"{m:4d} {int(prob.target.sum()):4d} {t_ex * 1000:9.2f} {plan:>26s} {ctext:>12s} {pl_t:>11s} "
              f"{agree:>9s} {ratio:>9s}", flush=True)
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
    return f"{f['method']}, expanded {f['expanded_objects']}, bounded {f['bounded_objects']}, log(upper/lower) " \
           f"{f['log_bound']:.2g}; rules: {'; '.join(f['rules'])}{'; ' + f['note'] if f['note'] else ''}"


def _scaled(problem, scale):
    from gal_ppl.grounding import GroundingProblem

    return GroundingProblem(problem.logical_forms, problem.log_prior, problem.classifiers, problem.logits * scale,
                            problem.object_ids, problem.target, relations=problem.relations,
                            relation_logits=problem.relation_logits)


def section_unsafe(args):
    from gal_ppl.inference import UnsupportedProblem, get_strategy

    print(f"\n2. {UNSAFE}, 50 objects, confident classifier outputs (x scale: logits multiplied)")
    for seed in range(args.seed, args.seed + 3):
        base = confident_scene(UNSAFE, 50, seed, ["ball", "cube", "red"], ["left_of"])
        for scale, tol in ((1.0, 1e-9), (2.5, 1e-9), (1.0, 1e-3), (2.5, 1e-3)):
            prob = _scaled(base, scale)
            spec = f"exact:bound_tol={tol:g}"
            try:
                post, t = timed(lambda: get_strategy(spec).posterior(prob), args.repeats)
                print(f"   seed {seed} x{scale} {spec}: |G| = {int(prob.target.sum())}: {t * 1000:.1f} ms; "
                      f"{_plan_line(post)}", flush=True)
            except UnsupportedProblem as exc:
                print(f"   seed {seed} x{scale} {spec}: |G| = {int(prob.target.sum())}: refused: {str(exc)[:160]}")


def section_chain(args):
    from gal_ppl.inference import UnsupportedProblem, get_strategy

    print(f"\n3. {CHAIN}, 20 objects, confident classifier outputs")
    for seed in range(args.seed, args.seed + 2):
        prob = confident_scene(CHAIN, 20, seed, ["ball", "block", "cube", "red"], ["behind", "left_of"])
        t0 = time.perf_counter()
        try:
            post = get_strategy("exact").posterior(prob)
            print(f"   seed {seed}: {time.perf_counter() - t0:.2f} s; {_plan_line(post)}")
        except UnsupportedProblem as exc:
            dt = time.perf_counter() - t0
            print(f"   seed {seed}: |G| = {int(prob.target.sum())}: refused after {dt:.2f} s: {exc}")


def section_model(args):
    from gal_ppl.grounding.families import generate_problem
    from gal_ppl.inference import UnsupportedProblem, get_strategy

    print(f"\n4. {RELATION}, G drawn from the model as grounding/families.py draws it")
    for m in (20, 50):
        prob = generate_problem("custom", m, seed=args.seed, forms=[RELATION])
        g = int(prob.target.sum())
        try:
            post, t = timed(lambda: get_strategy("exact").posterior(prob), 1)
            print(f"   {m} objects, |G| = {g}: {t:.2f} s; {_plan_line(post)}")
        except UnsupportedProblem as exc:
            print(f"   {m} objects, |G| = {g}: refused: {exc}")


def section_stability(args):
    import sys

    from gal_ppl.grounding import GroundingProblem
    from gal_ppl.grounding.lifted_eval import lifted_log_likelihood
    from gal_ppl.grounding.lifted_form import analyse_form
    from gal_ppl.logic import parse_lf

    sys.path.insert(0, ".")
    from tests.test_lifted import _mp_reference

    print("\n5. |G| = 20 of 21 objects against mpmath at 40 digits")
    m = 21
    g = torch.Generator().manual_seed(20)
    logits = 1.5 * torch.randn(m, 1, generator=g, dtype=torch.float64) + 2.0
    rel = torch.randn(m, m, 1, generator=g, dtype=torch.float64) + 1.0
    target = torch.ones(m, dtype=torch.bool)
    target[0] = False
    p = GroundingProblem([parse_lf(RELATION)], torch.zeros(1, dtype=torch.float64), ["red"], logits,
                         [f"o{i}" for i in range(m)], target, relations=["left_of"], relation_logits=rel)
    t0 = time.perf_counter()
    with torch.no_grad():
        v = lifted_log_likelihood(analyse_form(p.logical_forms[0]), logits, rel, ["red"], ["left_of"], target)
    t_l = time.perf_counter() - t0
    t0 = time.perf_counter()
    ref = float(_mp_reference(p))
    print(f"   float64 {float(v.log_lower):.15f} ({t_l:.2f} s), mpmath {ref:.15f} ({time.perf_counter() - t0:.0f} s): "
          f"relative error {abs(math.expm1(float(v.log_lower) - ref)):.2e}, condition number {v.kappa:.3g}, "
          f"estimate {v.rel_error:.2e}")


def main(args):
    torch.set_num_threads(1)
    for name in args.sections:
        {"relation": section_relation, "unsafe": section_unsafe, "chain": section_chain,
         "model": section_model}[name](args)
    if args.stability:
        section_stability(args)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sections", nargs="+", default=["relation", "unsafe", "chain", "model"],
                    choices=["relation", "unsafe", "chain", "model"])
    ap.add_argument("--sizes", nargs="+", type=int, default=[10, 14, 16, 20, 50, 100])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--problog-limit", type=float, default=120.0, help="seconds per ProbLog run (the cap)")
    ap.add_argument("--problog-max", type=int, default=16, help="largest |O| given to ProbLog")
    ap.add_argument("--mcsat", nargs="*", default=[], help="MC-SAT strategy specs to compare (section 1)")
    ap.add_argument("--stability", action="store_true", help="also |G| = 20 against mpmath (about a minute)")
    main(ap.parse_args())
