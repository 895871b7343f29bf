"""How much of a benchmark's language the vision-only baseline's thesaurus knows.

    .venv/bin/python benchmarks/kinect_vocabulary.py --data DIR [--data DIR2 ...]

For each dataset: the share of the examples' attribute-naming words and phrases (``words`` of
each example, as written: inflected, possibly misspelt) that
:func:`gal_ppl.experiments.thesaurus.lookup` does not map to the attribute they name (unknown,
or another attribute), over occurrences and over distinct words; and the share of all tokens
(``sentence.split()``) the thesaurus does not know at all.
"""

from __future__ import annotations

import argparse

from _common import cli_parser

from gal_ppl.data.io import load_dataset
from gal_ppl.experiments.thesaurus import lookup


def main(args: argparse.Namespace) -> None:

    for d in args.data:
        ds = load_dataset(d)
        occ = miss = toks = tok_unknown = 0
        distinct: dict[tuple[str, str], bool] = {}
        for e in ds.examples:
            for w, a in (e.words or {}).items():
                ok = lookup(w) == a
                occ += 1
                miss += not ok
                distinct[(w, a)] = ok
            for t in e.sentence.split():
                toks += 1
                tok_unknown += lookup(t) is None
        nd = len(distinct)
        print(f"{ds.name or d}: {len(ds.examples)} examples; attribute words the thesaurus does not map to "
              f"their attribute: {miss / occ:.1%} of {occ} occurrences, "
              f"{sum(not v for v in distinct.values()) / nd:.1%} of {nd} distinct; "
              f"tokens it does not know: {tok_unknown / toks:.1%} of {toks}")


if __name__ == "__main__":
    p = cli_parser(__doc__)
    p.add_argument("--data", action="append", required=True)
    main(p.parse_args())
