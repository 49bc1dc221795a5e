#!/usr/bin/env bash
# Jupyter for the notebooks in notebooks/ (idempotent): the package's `notebooks` extra
# (JupyterLab, the kernel, nbclient that tests/test_notebooks.py runs them with, ipywidgets for
# the progress bars, matplotlib), into the main Python.
#
#   bash setup.sh --with notebooks         # or: bash setup.d/notebooks.sh
#   jupyter lab notebooks/                 # then open 01_quickstart.ipynb
#   python3 -m pytest -m notebooks         # executes every notebook (-m "not notebooks" skips them)
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON="${PYTHON:-python3}"
"$PYTHON" -m pip install -q --disable-pip-version-check -e ".[notebooks]"
"$PYTHON" -c "import nbclient, ipykernel, matplotlib; print('setup.d/notebooks.sh: nbclient', nbclient.__version__, 'ipykernel', ipykernel.__version__)"
