"""How far three lessons on the ``gal serve`` page get, and how long the page's calls take.

On a small toys benchmark (rendered, seed 0) with the bootstrapped model of ``gal serve``
(the paper's six initial attributes), a new word "glorp" is taught through
:class:`gal_ppl.serve.TeachingSession` exactly as the page does: three lessons, each pointing
at every object of one attribute in one scene. Then every other scene is asked for "glorp"
and the selection is compared with the attribute's objects (exact-set accuracy and F1 over
objects). Two kinds of word:

- a new name for an attribute the model already perceives (``purple``): the lessons must
  move the parser's lexeme weights only;
- a new attribute (``blue``, ``red``): the lessons must also train a fresh classifier from a
  handful of objects.

``--learner sgd`` gives the page's earlier learner (``--passes`` online EM steps of size
``--lr``); the default is the M-steps of :mod:`gal_ppl.learning.fewshot`.

Also the milliseconds of one look, one lesson, one "ask me", and one comparison (exact, enum,
MC-SAT with 300 samples over every component) as the page makes them.

    .venv/bin/python benchmarks/serve_teaching.py [--scenes 12] [--learner mstep|sgd] [--passes 20] [--lr 0.1]
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from _common import cli_parser

SENTENCE = "these are the glorp objects"


def run_word(args, data, model_dir, attribute: str) -> dict:
    from gal_ppl.joint import JointModel
    from gal_ppl.serve import TeachingSession

    def truth(scene):
        return [o.id for o in scene.objects if attribute in o.attributes.values()]

    with_attr = [sid for sid, s in sorted(data.scenes.items()) if truth(s)]
    lessons, rest = with_attr[:3], [sid for sid in sorted(data.scenes) if sid not in with_attr[:3]]
    session = TeachingSession(JointModel.load(model_dir), data.scenes, Path(tempfile.mkdtemp()),
                              lesson_passes=args.passes, learning_rate=args.lr, mstep=args.learner == "mstep")
    t_lesson = []
    for sid in lessons:
        t0 = time.perf_counter()
        session.teach(SENTENCE, sid, truth(data.scene(sid)))
        t_lesson.append(time.perf_counter() - t0)
    exact, tp, fp, fn = 0, 0, 0, 0
    t_look = []
    for sid in rest:
        t0 = time.perf_counter()
        sel = set(session.look(SENTENCE, sid)["selected"])
        t_look.append(time.perf_counter() - t0)
        want = set(truth(data.scene(sid)))
        exact += sel == want
        tp, fp, fn = tp + len(sel & want), fp + len(sel - want), fn + len(want - sel)
    f1 = 2 * tp / max(1, 2 * tp + fp + fn)
    t0 = time.perf_counter()
    session.ask(SENTENCE, rest[0])
    t_ask = time.perf_counter() - t0
    t0 = time.perf_counter()
    session.compare(SENTENCE, rest[0], sample_counts=[25, 100, 400])
    t_compare = time.perf_counter() - t0
    best = session.lexemes(SENTENCE)["glorp"][0]
    return {"attribute": attribute, "lessons": lessons, "exact": exact, "asked": len(rest), "f1": f1,
            "lexeme": " ".join(best["constants"]) or "(nothing)", "weight": best["weight"],
            "lesson_ms": 1000 * sum(t_lesson) / len(t_lesson), "look_ms": 1000 * sum(t_look) / len(t_look),
            "ask_ms": 1000 * t_ask, "compare_ms": 1000 * t_compare}


def main(args) -> None:
    import torch

    torch.set_num_threads(1)
    from gal_ppl.bootstrap import bootstrap
    from gal_ppl.data.io import load_dataset
    from gal_ppl.experiments.splits import INITIAL, paper_split
    from gal_ppl.perception import featurize_dataset
    from gal_ppl.synth.benchmark import ensure_benchmark

    root = Path(args.out or tempfile.mkdtemp(prefix="gal-serve-bench-"))
    data_dir = ensure_benchmark(root / f"toys{args.scenes}", scenes=args.scenes, seed=0, progress=False)
    data = featurize_dataset(load_dataset(data_dir), progress=False)
    bootstrap(data, INITIAL, examples=paper_split(data, seed=0).init).save(root / "model")
    how = ("the classifier and parser M-steps (gal_ppl.learning.fewshot)" if args.learner == "mstep" else
           f"{args.passes} online EM updates at step size {args.lr}")
    print(f"{args.scenes} toys scenes, bootstrap on {', '.join(INITIAL)}; 3 lessons, each {how}; "
          "'glorp' asked in every other scene")
    print(f"{'word for':>9} {'kind':>14} {'exact sets':>11} {'F1':>5} {'top lexeme':>16} "
          f"{'lesson ms':>9} {'look ms':>8} {'ask ms':>7} {'compare ms':>10}")
    for attr in args.words.split(","):
        r = run_word(args, data, root / "model", attr)
        kind = "known attribute" if attr in INITIAL else "new attribute"
        lexeme = f"{r['lexeme']} {r['weight']:.2f}"
        print(f"{attr:>9} {kind:>14} {r['exact']:>5}/{r['asked']:<5} {r['f1']:5.2f} {lexeme:>16} "
              f"{r['lesson_ms']:9.0f} {r['look_ms']:8.0f} {r['ask_ms']:7.0f} {r['compare_ms']:10.0f}")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    ap.add_argument("--scenes", type=int, default=12)
    ap.add_argument("--passes", type=int, default=20, help="online EM updates per lesson")
    ap.add_argument("--lr", type=float, default=0.1)
    ap.add_argument("--learner", choices=("mstep", "sgd"), default="mstep",
                    help="the page's learner (mstep, the default) or the paper's plain online EM steps (sgd)")
    ap.add_argument("--words", default="purple,blue,red", help="attributes to teach as 'glorp'")
    ap.add_argument("--out", default=None, help="folder for the benchmark and model (default: a temp folder)")
    main(ap.parse_args())
