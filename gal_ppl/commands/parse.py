"""``gal parse MODEL "sentence"``: the top logical forms with P(z|x) and the best derivation."""

from __future__ import annotations

from pathlib import Path

from gal_ppl.commands._common import positive_int
from gal_ppl.data.files import dumps_json
from gal_ppl.errors import GalError

HELP = "parse a sentence into logical forms with a trained parser"
DESCRIPTION = ("Print the top-N logical forms of a sentence with their probabilities P(z|x) and "
               "draw the best derivation (words, categories, logical forms) as in Figure 2 of "
               "Matuszek et al. (2012). MODEL is a model directory (the parser at MODEL/parser/) "
               "or a directory written by Parser.save.")


def add_arguments(p) -> None:
    p.add_argument("model", help="model directory (MODEL/parser/) or a saved parser directory")
    p.add_argument("sentence", help="the sentence to parse")
    p.add_argument("--beam", type=positive_int, default=10,
                   help="beam size per span and forms shown (default 10)")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")


def run(args) -> int:
    import torch  # noqa: PLC0415  off gal --help's path

    from gal_ppl.ccg import Parser  # noqa: PLC0415  off gal --help's path

    torch.set_num_threads(1)
    root = Path(args.model)
    where = root / "parser" if (root / "parser" / "parser.json").exists() else root
    if not (where / "parser.json").exists():
        raise GalError(f"{root}: no parser found (expected {root}/parser/parser.json or {root}/parser.json)")
    if args.beam < 1:
        raise GalError(f"--beam must be at least 1, got {args.beam}")
    folder = root if where != root else root.parent   # MODEL, or MODEL/parser given itself
    if (folder / "model.json").is_file() and (folder / "parser" / "parser.json").is_file():
        from gal_ppl.model_files import read_parser  # noqa: PLC0415  off gal --help's path

        parser = read_parser(folder, Parser)   # θ is in the model folder's tensor file
    else:
        parser = Parser.load(where)
    result = parser.parse(args.sentence, beam=args.beam)
    if args.json:
        out = result.to_dict()
        out["derivation"] = result.derivation(0).to_dict() if len(result) else None
        print(dumps_json(out, ensure_ascii=False, indent=1))
        return 0 if len(result) else 1
    if result.reason:
        print(f"note: {result.reason}")
    if not len(result):
        return 1
    for z, p in zip(result.logical_forms, result.probs(), strict=True):
        print(f"{p:8.4f}  {z}")
    print()
    print(result.derivation(0).draw())
    if result.skipped:
        print(f"\nskipped: {' '.join(result.skipped)}")
    return 0
