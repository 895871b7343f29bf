"""gal bootstrap: the supervised start (parser from logical forms, classifiers from labels)."""

from __future__ import annotations

from gal_ppl.commands._common import add_data_selection, load_data, set_threads

HELP = "train the initial model from labelled examples (logical forms and classifier labels)"


def add_arguments(p):
    p.add_argument("data", metavar="DATA", help="dataset folder")
    p.add_argument("--attributes", required=True,
                   help="comma-separated attributes to learn, e.g. yellow,orange,purple,cylinder,sphere,brick")
    p.add_argument("-o", "--out", required=True, metavar="MODEL", help="model folder to write")
    p.add_argument("--passes", type=int, default=10, help="parser training passes (default 10)")
    p.add_argument("--beam", type=int, default=10)
    p.add_argument("--seed", type=int, default=0)
    add_data_selection(p)


def run(args) -> int:
    set_threads()
    from gal_ppl.bootstrap import bootstrap, supervised_examples

    ds = load_data(args)
    attrs = [a.strip() for a in args.attributes.split(",") if a.strip()]
    model = bootstrap(ds, attrs, extractor=ds.config.get("extractor", args.extractor or "fast"),
                      parser_passes=args.passes, beam=args.beam, seed=args.seed)
    model.config["data"] = str(args.data)
    model.save(args.out)
    n = len(supervised_examples(ds, attrs))
    print(f"bootstrapped from {n} examples ({', '.join(attrs)}); model written to {args.out}")
    return 0
