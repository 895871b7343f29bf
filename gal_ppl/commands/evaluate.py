"""gal evaluate: precision, recall and F1 of object selection on a dataset."""

from __future__ import annotations

from gal_ppl.commands._common import (
    add_data_selection,
    add_force,
    add_inference,
    add_presuppose,
    check_data_folder,
    load_data,
    optional_out,
    strategy_and_model,
)

HELP = "precision, recall and F1 of a model's object selections on a dataset"


def add_arguments(p):
    p.add_argument("model", metavar="MODEL")
    p.add_argument("data", metavar="DATA")
    add_inference(p)
    add_presuppose(p)
    p.add_argument("--json", action="store_true", help="print scores and per-example predictions as JSON")
    p.add_argument("-o", "--out", metavar="FILE.json", help="also write the JSON here (atomically)")
    p.add_argument("--by-construction", action="store_true",
                   help="also report per construction of the gold logical forms (count, coordination, "
                        "superlative, other, between, relational, ...): scores and how many statements "
                        "had no reading, had their inference refused, or selected nothing")
    add_force(p)
    add_data_selection(p)


def run(args) -> int:
    check_data_folder(args.data)
    with optional_out(args.out, "evaluation", args, inputs=[args.data, args.model, args.examples]):
        return _run(args)


def _run(args) -> int:
    from gal_ppl.data.files import atomic_write_json, dumps_json  # noqa: PLC0415  off gal --help's path
    from gal_ppl.evaluation import evaluate_model  # noqa: PLC0415  off gal --help's path
    from gal_ppl.inference import UnsupportedProblem  # noqa: PLC0415  off gal --help's path

    strategy, model = strategy_and_model(args)
    ds = load_data(args, extractor=args.extractor or model.extractor, progress=not args.json)
    # a refused inference selects nothing and is counted, so that the breakdown below still comes
    scores, rows = evaluate_model(model, ds, strategy, progress=not args.json, presuppose=args.presuppose,
                                  refused=(UnsupportedProblem,))
    out = {"format": "gal-ppl-evaluation", "model": str(args.model), "data": str(args.data),
           "inference": args.inference, "presuppose": bool(args.presuppose),
           "refused": sum("refused" in r for r in rows),
           "averaging": "precision/recall/f1: micro over objects; example_*: per example "
                        "(precision over non-empty selections)",
           "scores": scores.to_json(), "predictions": rows}
    if getattr(args, "by_construction", False):
        from gal_ppl.experiments.counting import evaluate_by_construction  # noqa: PLC0415  off gal --help's path

        out["by_construction"] = evaluate_by_construction(model, ds, strategy, ds.examples,
                                                         presuppose=args.presuppose)
    if args.out:
        atomic_write_json(args.out, out)
    if args.json:
        print(dumps_json(out, indent=1))
    else:
        s = scores
        print(f"{s.examples} examples: precision {s.precision:.3f}  recall {s.recall:.3f}  F1 {s.f1:.3f} "
              f"(micro over objects); per example P {s.example_precision:.3f} R {s.example_recall:.3f} "
              f"F1 {s.example_f1:.3f}; {s.exact_matches} exact, {s.empty_selections} empty selections"
              + (f" ({out['refused']} of them refused by the strategy)" if out["refused"] else ""))
        for kind, r in sorted(out.get("by_construction", {}).items()):
            print(f"  {kind}: {r['examples']} examples, F1 {r['f1']:.3f}, exact set {r['exact_set']:.3f}; "
                  f"no reading {r['no_reading']}, refused {r['refused']}, empty {r['empty']}")
    return 0
