"""Writing benchmark results: one markdown table and one JSON file per run, in bench/results/."""

from __future__ import annotations

import json
from pathlib import Path

RESULTS_DIR = Path(__file__).resolve().parent / "results"


def write_results(name: str, markdown: str, payload: dict, wall_s: float) -> None:
    """Writes ``results/<name>.md`` and ``.json`` and prints the table."""
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    (RESULTS_DIR / f"{name}.md").write_text(markdown)
    (RESULTS_DIR / f"{name}.json").write_text(json.dumps(payload, indent=1))
    print()
    print(markdown)
    print(f"wrote {RESULTS_DIR / name}.md and .json ({wall_s:.0f} s)")
