"""The notebooks in notebooks/ run from start to end, as a user's Jupyter would run them.

Each notebook executes in a fresh Jupyter kernel (nbclient) started in an empty folder that is
not the checkout, so a path relative to the repository fails here as it would for a user whose
Jupyter starts in ``notebooks/``. A cell that raises fails the test, naming the cell. These tests
carry the ``notebooks`` marker (about a minute each on 2 CPU cores): ``pytest -m notebooks`` runs
only them, ``pytest -m "not notebooks"`` skips them; without the ``notebooks`` extra
(``bash setup.sh --with notebooks``) they are skipped with that command.

The fast checks beside them (no marker) hold for every notebook in git: outputs stripped, a
first cell saying what the notebook shows, a last section with the numbers it produced.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
#: The notebooks of issue 41.
EXPECTED = ("01_quickstart", "02_inverse_rendering", "03_clay_vs_rgb", "04_relight_and_validate",
            "05_custom_plugin")
#: Seconds one cell may take before the kernel is stopped (the slowest, 03's two trainings,
#: takes about two minutes on 2 busy cores).
CELL_TIMEOUT = 900


def _cells(path: Path) -> list[dict]:
    return json.loads(path.read_text())["cells"]


def _source(cell: dict) -> str:
    return "".join(cell["source"])


def test_the_notebooks_of_the_issue_are_there():
    assert [p.stem for p in NOTEBOOKS if p.stem in EXPECTED] == list(EXPECTED), [p.stem for p in NOTEBOOKS]


def test_the_readme_links_every_notebook():
    readme = (ROOT / "README.md").read_text()
    missing = [p.name for p in NOTEBOOKS if f"](notebooks/{p.name})" not in readme]
    assert not missing, f"README.md's Notebooks section does not link {missing}"


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_the_notebook_is_stored_without_outputs_and_says_what_it_shows(path):
    cells = _cells(path)
    for i, cell in enumerate(cells):
        if cell["cell_type"] == "code":
            assert cell["outputs"] == [] and cell["execution_count"] is None, \
                f"{path.name}: cell {i} holds outputs; clear them before committing"
    first = _source(cells[0])
    assert cells[0]["cell_type"] == "markdown" and first.startswith("# ") and "What this shows" in first, \
        f"{path.name}: the first cell must be a markdown title saying what the notebook shows"
    assert "numbers this notebook produced" in _source(cells[-2]).lower() and cells[-1]["cell_type"] == "code", \
        f"{path.name}: the notebook must end with a section printing the numbers it produced"
    code = "\n".join(_source(c) for c in cells if c["cell_type"] == "code")
    # Inputs come from the package (mi_claygs.resources), never from the working directory.
    assert not re.search(r"""['"](\.\./)?(scenes|data|notebooks)/""", code), \
        f"{path.name}: a path relative to the working directory; use mi_claygs.resources"


@pytest.mark.notebooks
@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_the_notebook_runs_from_any_folder(path, tmp_path, monkeypatch):
    nbclient = pytest.importorskip("nbclient", reason="the notebooks extra: bash setup.sh --with notebooks")
    nbformat = pytest.importorskip("nbformat", reason="the notebooks extra: bash setup.sh --with notebooks")
    pytest.importorskip("ipykernel", reason="the notebooks extra: bash setup.sh --with notebooks")
    pytest.importorskip("matplotlib", reason="the notebooks extra: bash setup.sh --with notebooks")

    cwd, scratch = tmp_path / "cwd", tmp_path / "tmp"
    cwd.mkdir()
    scratch.mkdir()
    monkeypatch.setenv("TMPDIR", str(scratch))   # the kernel inherits it: the notebooks' temp folders
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    nb = nbformat.read(path, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=CELL_TIMEOUT, kernel_name="python3",
                                     resources={"metadata": {"path": str(cwd)}})
    client.execute()   # raises CellExecutionError with the failing cell and its traceback

    code = [c for c in nb.cells if c.cell_type == "code"]
    errors = [o for c in code for o in c.outputs if o.output_type == "error"]
    assert not errors, errors
    last = "".join(o.get("text", "") for o in code[-1].outputs if o.output_type == "stream")
    assert re.search(r"\d", last), f"{path.name}: its last cell printed no numbers: {last!r}"
    pictures = sum("image/png" in o.get("data", {}) for c in code for o in c.outputs)
    assert pictures >= 2, f"{path.name}: {pictures} pictures"
    assert not any(cwd.iterdir()), f"{path.name} wrote into the working folder: {list(cwd.iterdir())}"


def test_writing_a_runs_curves_leaves_the_callers_matplotlib_backend_alone(tmp_path):
    """write_outputs draws curves.png with matplotlib; it once switched the process to Agg, after
    which a notebook's own plt.show() showed nothing (04_relight_and_validate writes a run)."""
    matplotlib = pytest.importorskip("matplotlib", reason="the plots extra: pip install 'mi-claygs[plots]'")
    from mi_claygs.train.plots import plot_curves

    before = matplotlib.get_backend()
    matplotlib.use("svg")   # stands in for Jupyter's inline backend: anything but Agg
    try:
        history = [{"it": float(i), "loss": 1.0 / i, "rgb": 0.5 / i, "psnr": 20.0 + i, "surfels": 100.0,
                    "phase": 1.0} for i in range(1, 6)]
        plot_curves(history, tmp_path / "curves.png", use_matplotlib=True)
        assert matplotlib.get_backend() == "svg"
        assert (tmp_path / "curves.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    finally:
        matplotlib.use(before)
