"""gal bootstrap: the supervised start (parser from logical forms, classifiers from labels)."""

from __future__ import annotations

import inspect

from gal_ppl.commands._common import (
    add_data_selection,
    add_force,
    check_data_folder,
    load_data,
    positive_int,
    prepare_out,
    set_threads,
)
from gal_ppl.errors import GalError

HELP = "train the initial model from labelled examples (logical forms and classifier labels)"


def add_arguments(p):
    p.add_argument("data", metavar="DATA", help="dataset folder")
    p.add_argument("--attributes", required=True,
                   help="comma-separated attributes to learn, e.g. yellow,orange,purple,cylinder,sphere,brick")
    p.add_argument("-o", "--out", required=True, metavar="MODEL", help="model folder to write")
    p.add_argument("--passes", type=positive_int, default=10, help="parser training passes (default 10)")
    p.add_argument("--beam", type=positive_int, default=10)
    p.add_argument("--seed", type=int, default=0)
    add_force(p)
    add_data_selection(p)


def sentence_cap() -> int:
    """The parser's sentence-length cap (``Parser(max_tokens=...)``'s default)."""

    from gal_ppl.ccg import Parser  # noqa: PLC0415  off gal --help's path

    return int(inspect.signature(Parser).parameters["max_tokens"].default)


def within_cap(examples, cap: int):
    """``(kept, skipped)``: examples whose sentence has at most ``cap`` words, and the rest. The
    parser reads only the first ``cap`` words of a sentence, and learning a logical form from a
    longer one would search every split of it (minutes for one 300-word sentence)."""
    try:
        from gal_ppl.ccg.parser import tokenize  # noqa: PLC0415  off gal --help's path
    except ImportError:  # pragma: no cover - the tokenizer moved
        def tokenize(s):
            return s.split()
    kept, skipped = [], []
    for e in examples:
        (kept if len(tokenize(e.sentence)) <= cap else skipped).append(e)
    return kept, skipped


def run(args) -> int:
    attrs = [a.strip() for a in args.attributes.split(",") if a.strip()]
    if not attrs:
        raise GalError("--attributes names no attribute")
    check_data_folder(args.data)
    with prepare_out(args.out, "model", args, inputs=[args.data, args.examples]):
        set_threads()
        from gal_ppl.bootstrap import bootstrap, supervised_examples  # noqa: PLC0415  off gal --help's path

        ds = load_data(args)
        cap = sentence_cap()
        sup, skipped = within_cap(supervised_examples(ds, attrs), cap)
        if skipped:
            print(f"skipped {len(skipped)} labelled example(s) longer than the parser's cap of {cap} words "
                  f"(first: {skipped[0].id})")
        if not sup:
            raise GalError(f"no labelled example (with a logical form) of {', '.join(attrs)} within "
                           f"{cap} words in {args.data}")
        model = bootstrap(ds, attrs, extractor=ds.config.get("extractor", args.extractor or "fast"),
                          examples=sup, parser_passes=args.passes, beam=args.beam, seed=args.seed)
        model.config["data"] = str(args.data)
        model.save(args.out)
    print(f"bootstrapped from {len(sup)} examples ({', '.join(attrs)}); model written to {args.out}")
    print(unreached_line(model.config["bootstrap"]))
    return 0


def unreached_line(info: dict) -> str:
    """How many labelled gold logical forms the trained parser puts in no beam (bootstrap's
    ``config["bootstrap"]``: ``unreached`` of ``examples``, the first ``unreached_ids``)."""
    n, k = int(info.get("examples", 0)), int(info.get("unreached", 0))
    if not k:
        return f"the parser reaches the gold logical form of all {n} labelled sentences"
    ids = list(info.get("unreached_ids", []))[:5]
    more = ", ..." if k > len(ids) else ""
    return (f"the parser could not reach the gold logical form of {k} of {n} labelled sentences "
            f"(in no beam; first: {', '.join(ids)}{more})")
