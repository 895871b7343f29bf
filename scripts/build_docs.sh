#!/usr/bin/env bash
# Build the documentation site into docs/_build/html (open docs/_build/html/index.html):
# the pages of docs/, every tutorial of examples/ converted to a notebook and executed top to
# bottom at the size of its parameters cell, and the API reference of each package's __all__.
# Warnings are errors (-W --keep-going: all of them are listed, then it fails), references to
# gal_ppl names must resolve (-n), and an error in any notebook cell fails the build.
#
#   bash scripts/build_docs.sh            # needs: .venv/bin/python -m pip install -e '.[docs]'
#   bash scripts/build_docs.sh -E         # extra sphinx-build options: -E rebuilds everything
#   GAL_DOCS_EXECUTE=cache bash scripts/build_docs.sh   # re-execute only notebooks whose code changed
#   GAL_DOCS_EXECUTE=off bash scripts/build_docs.sh     # no notebook executed: links and references only
#
# The real-frames tutorial reads the PCL sample frames from $GAL_REAL_DATA, or, when it is
# unset, from the project's data folder beside the repository if that is there (CI has it).
set -euo pipefail
cd "$(dirname "$0")/.."
case "${1:-}" in -h|--help) sed -n '2,14p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;; esac
PY=.venv/bin/python
"$PY" -c "import sphinx, myst_nb, jupytext, furo, ipykernel" 2>/dev/null || {
    echo "build_docs: the docs tools are missing; run: .venv/bin/python -m pip install -e '.[docs]'" >&2; exit 1; }
if [ -z "${GAL_REAL_DATA:-}" ] && [ -d ../shared/data/real ]; then
    GAL_REAL_DATA="$(cd ../shared/data/real && pwd)"
    export GAL_REAL_DATA
fi
# the notebooks' kernel is this interpreter; one thread each, no display
export MPLBACKEND=Agg OMP_NUM_THREADS=1 PYTHONHASHSEED=0 PYDEVD_DISABLE_FILE_VALIDATION=1
# every notebook runs on every build by default: a cached run would keep what it saw before
# (say, no real frames) when only the environment changed
export GAL_DOCS_EXECUTE="${GAL_DOCS_EXECUTE:-force}"
"$PY" -m ipykernel install --sys-prefix --name python3 --display-name "Python 3 (gal-ppl)" >/dev/null
start=$(date +%s)
"$PY" -m sphinx -b html -W --keep-going -n -q "$@" docs docs/_build/html
echo "build_docs: docs/_build/html/index.html built in $(( $(date +%s) - start )) s"
