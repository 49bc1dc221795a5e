"""Reading trained runs and writing benchmark results (one markdown table and one JSON file per
run, in bench/results/)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

RESULTS_DIR = Path(__file__).resolve().parent / "results"


def run_folder(parser: argparse.ArgumentParser, flag: str, name: str) -> Path:
    """The folder of a finished run (one holding ``surfels.ply``): ``name`` as given, or relative
    to ``bench/`` (where ``bench_clay_guidance.py`` keeps ``results/runs/``). Anything else is a
    ``parser.error`` that names ``flag``, both places looked in, and what to give instead."""
    for p in (Path(name), Path(__file__).resolve().parent / name):
        if (p / "surfels.ply").is_file():
            return p
    parser.error(f"{flag} {name}: no surfels.ply there (looked in {Path(name).resolve()} and under "
                 f"bench/); give the folder of a finished run, as bench_clay_guidance.py or "
                 f"python -m mi_claygs.optimize writes it")


def write_results(name: str, markdown: str, payload: dict, wall_s: float) -> None:
    """Writes ``results/<name>.md`` and ``.json`` and prints the table."""
    RESULTS_DIR.mkdir(parents=True, exist_ok=True)
    (RESULTS_DIR / f"{name}.md").write_text(markdown)
    (RESULTS_DIR / f"{name}.json").write_text(json.dumps(payload, indent=1))
    print()
    print(markdown)
    print(f"wrote {RESULTS_DIR / name}.md and .json ({wall_s:.0f} s)")
