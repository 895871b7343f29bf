#!/usr/bin/env bash
# mypy on the typed seams ([tool.mypy] in pyproject.toml says which files and how strictly).
#
# The package maps models/ and inference/ into gal_ppl (pyproject.toml [tool.setuptools]
# package-dir), which mypy cannot follow in an editable install; so it checks a shadow tree
# of links, gal_ppl/ with gal_ppl/models -> models/ and gal_ppl/inference -> inference/,
# and reports the paths as they are in the repository.
#   bash scripts/typecheck.sh [mypy options]     (run from anywhere; exit status is mypy's)
set -uo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
py="${PYTHON:-$repo/.venv/bin/python}"
shadow="$(mktemp -d)"
trap 'rm -rf "$shadow"' EXIT
mkdir "$shadow/gal_ppl"
for entry in "$repo"/gal_ppl/*; do
    ln -s "$entry" "$shadow/gal_ppl/$(basename "$entry")"
done
ln -s "$repo/models" "$shadow/gal_ppl/models"
ln -s "$repo/inference" "$shadow/gal_ppl/inference"
cd "$shadow" || exit 1
"$py" -m mypy --config-file "$repo/pyproject.toml" --cache-dir "$repo/.mypy_cache" "$@" 2>&1 \
    | sed -e "s#^gal_ppl/models/#models/#" -e "s#^gal_ppl/inference/#inference/#"
exit "${PIPESTATUS[0]}"
