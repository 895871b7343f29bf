"""Test oracles, written once: brute force over every possible world, and the bare learner.

- :func:`brute_force`: sums ``P(z|x) P(w|O) [P(r|O)] [z(w, r) = G]`` over every logical form
  and every assignment of every classifier atom (and relation atom) with the logic package's
  own evaluator. Exponential: for problems of a few objects only.
- :func:`bare_online_em`: the online EM update written by hand in plain torch (closed-form
  objective, ``torch.autograd.grad``, ``p.add_``), the reference the Pyro training loop
  must reproduce.
"""

from __future__ import annotations

import itertools
import math

import numpy as np
import torch

from gal_ppl.logic import evaluate


def brute_force(problem):
    """Every world summed. Returns ``(log P(G|x,O), P(z|G) (N,), P(w=1|G) (|O|,K), set_probs)``;
    with relations also ``P(r=1|G)`` (|O|,|O|,R) as a fifth element. ``set_probs`` maps every
    selection ``G'`` (frozenset of ids) to ``P(G'|x,O)``. ``G`` is ``problem.target`` (may be
    None: then the posteriors are of nothing and only ``set_probs`` is meaningful)."""
    lp = problem.log_prior.detach().double()
    lg = problem.logits.detach().double()
    m, k = lg.shape
    ids = problem.object_ids
    rels = list(getattr(problem, "relations", []) or [])
    rl = problem.relation_logits.detach().double() if rels else None
    pairs = [(a, b) for a in range(m) for b in range(m) if a != b]
    target = (None if problem.target is None else
              frozenset(o for o, t in zip(ids, problem.target.tolist()) if t))
    n_w, n_r = m * k, len(pairs) * len(rels)
    joint_z = torch.full((len(lp),), -math.inf, dtype=torch.float64)
    w_num = torch.zeros(m, k, dtype=torch.float64)
    r_num = torch.zeros(m, m, max(len(rels), 1), dtype=torch.float64)
    sets: dict[frozenset, float] = {}
    total = 0.0   # P(G) summed in the same order as the marginals' numerators: a sure atom is exactly 1
    ls_pos, ls_neg = torch.nn.functional.logsigmoid(lg), torch.nn.functional.logsigmoid(-lg)
    for bits in itertools.product([0, 1], repeat=n_w + n_r):
        w = torch.tensor(bits[:n_w], dtype=torch.float64).reshape(m, k)
        lw = float((w * ls_pos + (1 - w) * ls_neg).sum())
        truth = {(c, ids[o]): bool(w[o, j]) for o in range(m) for j, c in enumerate(problem.classifiers)}
        r = torch.zeros(m, m, max(len(rels), 1), dtype=torch.float64)
        if rels:
            for name in rels:          # r(o, o) is false: an object is not left of itself
                for a in range(m):
                    truth[(name, ids[a], ids[a])] = False
            rb = bits[n_w:]
            for q, (a, b) in enumerate(pairs):
                for j, name in enumerate(rels):
                    v = rb[q * len(rels) + j]
                    r[a, b, j] = v
                    x = float(rl[a, b, j])
                    lw += -math.log1p(math.exp(-x)) if v else -math.log1p(math.exp(x))
                    truth[(name, ids[a], ids[b])] = bool(v)
        for i, z in enumerate(problem.logical_forms):
            sel = evaluate(z, ids, truth)
            p = math.exp(lw + float(lp[i]))
            sets[sel] = sets.get(sel, 0.0) + p
            if sel == target:
                joint_z[i] = float(np.logaddexp(float(joint_z[i]), lw + float(lp[i])))
                w_num += p * w
                r_num += p * r
                total += p
    ll = float(joint_z.logsumexp(0))
    if math.isinf(ll):
        post_z, post_w, post_r = torch.zeros_like(joint_z), torch.zeros_like(w_num), torch.zeros_like(r_num)
    else:
        post_z = torch.softmax(joint_z, 0)
        post_w = w_num / total
        post_r = r_num / total
    if rels:
        return ll, post_z, post_w, sets, post_r
    return ll, post_z, post_w, sets


def bare_online_em(model, data, examples, passes=2, learning_rate=0.1, decay=1e-5, seed=0,
                   new_classifiers=None, init_scale=0.01):
    """The paper's online EM by hand: per example one ascent step ``p += α_t ∇ log P(G|x,O)``
    with ``α_t = α_0 / (1 + c·t)``, exact closed-form objective, examples in the order of
    ``numpy.random.default_rng([seed, pass])``. Returns the number of updates. It is
    :func:`bare_minibatch_em` with one example a step (the sum of one log-likelihood is it)."""
    return bare_minibatch_em(model, data, examples, passes=passes, learning_rate=learning_rate, decay=decay,
                             seed=seed, new_classifiers=new_classifiers, init_scale=init_scale, batch_size=1)


def bare_minibatch_em(model, data, examples, passes=2, learning_rate=0.1, decay=1e-5, seed=0,
                      new_classifiers=None, init_scale=0.01, batch_size=1):
    """Minibatch online EM by hand: per minibatch of ``batch_size`` consecutive examples of the
    pass's order (a pass ends on a smaller batch), one ascent step
    ``p += α_t Σ_b ∇ log P(G_b|x_b,O_b)`` at the batch's starting parameters, ``t`` = the
    examples stepped on before it, inconsistent and empty examples left out. Per-example
    closed form (``ExactStrategy.log_likelihood``), ``torch.autograd.grad``, ``p.add_``.
    Returns the number of examples stepped on."""
    from gal_ppl.inference.exact import ExactStrategy
    from gal_ppl.joint import scene_features
    from gal_ppl.learning import add_new_words

    exs = list(examples)
    add_new_words(model, [e.sentence for e in exs],
                  {"color": 3, "shape": 3} if new_classifiers is None else new_classifiers,
                  seed=seed, init_scale=init_scale)
    strategy = ExactStrategy()
    channels = sorted(set(model.bank.channels))
    feats = {sid: scene_features(data.scene(sid), channels) for sid in {e.scene for e in exs}}
    t = 0
    for k in range(passes):
        order = np.random.default_rng([int(seed), k]).permutation(len(exs))
        for start in range(0, len(order), batch_size):
            lls = []
            for i in order[start:start + batch_size]:
                ex = exs[int(i)]
                problem = model.problem(ex.sentence, data.scene(ex.scene), target=ex.target,
                                        beam=model.beam, features=feats[ex.scene])
                if problem is None:
                    continue
                ll = strategy.log_likelihood(problem)
                if math.isfinite(float(ll.detach())):
                    lls.append(ll)
            if not lls:
                continue
            params = [model.parser.weights] + list(model.bank.parameters())
            for p in params:
                p.requires_grad_(True)
            grads = torch.autograd.grad(torch.stack(lls).sum(), params, allow_unused=True)
            lr = learning_rate / (1.0 + decay * t)
            with torch.no_grad():
                for p, g in zip(params, grads):
                    if g is not None and torch.isfinite(g).all():
                        p.add_(g, alpha=lr)
            t += len(lls)
    return t
