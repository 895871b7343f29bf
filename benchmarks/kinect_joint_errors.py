"""Where a joint run's test errors come from, example by example (issue 26's diagnosis).

    .venv/bin/python benchmarks/kinect_joint_errors.py --data DIR --results OUT [--model NAME] [--[no-]spelling]

``OUT`` is a ``gal experiment paper --out`` folder; its run 0 model (``models/joint-run0``) is
scored again on the test split of ``results.json`` (the split seed recorded there). Each test
example falls in the first of these classes that applies:

* ``correct``: the selection is the target;
* ``lost``: its target holds an object perception lost (scored as missed);
* ``no parse``: the parser gave no logical form;
* ``wrong form``: the top form's constants (each new constant read as the attribute it ended
  up meaning, :func:`gal_ppl.experiments.analysis.constant_meanings` over the training
  examples) are not the example's attributes; split by the attribute words the parser does not
  know at all (no lexeme, never in a supervised sentence: skipped) and, of those, the ones that
  are within one edit (Damerau) of a word it knows;
* ``grounding``: right form, wrong objects.

For each class: examples, and the false positives and negatives it adds to the micro F1. The
unknown words are listed with their counts.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

from _common import add_data, cli_parser

from gal_ppl.ccg.parser import tokenize
from gal_ppl.ccg.spelling import within_one_edit
from gal_ppl.data.io import load_dataset
from gal_ppl.evaluation import evaluate_model
from gal_ppl.experiments import analysis
from gal_ppl.experiments.splits import paper_split
from gal_ppl.inference import get_strategy
from gal_ppl.joint import JointModel
from gal_ppl.logic import constants, parse_lf
from gal_ppl.perception import featurize_dataset
from gal_ppl.perception.pipeline import has_lost_target


def _classify(e, r, sel, tgt, meanings, attributes) -> tuple[str, list[tuple[str, str]]]:
    """The example's class and, for a wrong form, its (surface word, attribute) pairs missing
    from the form."""
    if sel == tgt:
        return "correct", []
    if has_lost_target(e):
        return "lost", []
    if r["logical_form"] is None:
        return "no parse", []
    read = {meanings.get(c) or c for c in constants(parse_lf(r["logical_form"])) if c in meanings or c in attributes}
    if read == set(e.attributes):
        return "grounding", []
    return "wrong form", [(w, a) for w, a in (e.words or {}).items() if a not in read]


def main(args: argparse.Namespace) -> None:
    out = Path(args.results)
    res = json.loads((out / "results.json").read_text())
    seed = int(res["config"]["seed"])
    ds = featurize_dataset(load_dataset(args.data), extractor=res["config"]["extractor"], keep_lost=True)
    split = paper_split(ds, seed=seed, initial=res["config"]["initial"])
    model = JointModel.load(out / "models" / args.model)
    if args.spelling is not None:
        model.parser.spelling = args.spelling
    vocab = model.parser.vocabulary()
    new = [c for c in model.bank.names_ if c.startswith("NEW")]
    meanings = {c: m["meaning"] for c, m in analysis.constant_meanings(model.parser, new, split.train).items()}
    _, rows = evaluate_model(model, ds, get_strategy(res["config"]["inference"]), split.test)
    by_id = {e.id: e for e in split.test}
    classes: dict[str, list] = {k: [] for k in ("correct", "lost", "no parse", "wrong form", "grounding")}
    unknown: Counter = Counter()
    unknown_near: Counter = Counter()
    wrong_words: Counter = Counter()
    unknown_all = attr_all = 0
    for r in rows:
        e = by_id[r["id"]]
        sel, tgt = set(r["selected"]), set(r["target"])
        fp, fn = len(sel - tgt), len(tgt - sel)
        toks = tokenize(e.sentence)
        unk = [t for t in toks if t not in vocab]
        attr_tokens = {t for w in (e.words or {}) for t in tokenize(w)}
        attr_all += sum(1 for t in toks if t in attr_tokens)
        unknown_all += sum(1 for t in unk if t in attr_tokens)
        cls, missing = _classify(e, r, sel, tgt, meanings, ds.attributes)
        for w, a in missing:
            wrong_words[(w, a, "unknown" if any(t not in vocab for t in tokenize(w)) else "known")] += 1
        if cls != "correct":
            for t in unk:
                if t in attr_tokens:
                    unknown[t] += 1
                    if any(within_one_edit(t, v) for v in vocab if len(v) >= 3):
                        unknown_near[t] += 1
        classes[cls].append({"id": e.id, "sentence": e.sentence, "attributes": list(e.attributes),
                             "form": r["logical_form"], "fp": fp, "fn": fn})
    print(f"run 0 model {args.model}: {len(rows)} test examples; new constants mean {meanings}")
    print("| class | examples | false positives | false negatives |\n| --- | --- | --- | --- |")
    for k, v in classes.items():
        print(f"| {k} | {len(v)} | {sum(x['fp'] for x in v)} | {sum(x['fn'] for x in v)} |")
    print(f"\nattribute-naming tokens of the test sentences unknown to the parser: {unknown_all} of {attr_all}")
    print(f"attribute words unknown to the parser in wrong examples: {sum(unknown.values())} "
          f"({sum(unknown_near.values())} within one edit of a known word): {dict(unknown.most_common())}")
    print(f"attribute words missing from a wrong form: {dict(wrong_words.most_common(30))}")
    if args.show:
        for k in ("no parse", "wrong form", "grounding"):
            print(f"\n## {k}")
            for x in classes[k]:
                print(f"- {x['sentence']!r} {x['attributes']} -> {x['form']} (fp {x['fp']}, fn {x['fn']})")


if __name__ == "__main__":
    ap = cli_parser(__doc__)
    add_data(ap, required=True)
    ap.add_argument("--results", required=True, help="a gal experiment paper --out folder")
    ap.add_argument("--model", default="joint-run0", help="the model folder under OUT/models")
    ap.add_argument("--spelling", action=argparse.BooleanOptionalAction, default=None,
                    help="the parser's spelling option (default: as the model was saved)")
    ap.add_argument("--show", action="store_true", help="list every wrong example")
    main(ap.parse_args())
