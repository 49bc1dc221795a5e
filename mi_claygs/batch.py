"""Reconstructing many datasets: ``mi-claygs-optimize DATASET DATASET... --out ROOT
[--scheduler dask --workers K | --scheduler ADDRESS]``.

Each dataset is one job of :mod:`mi_claygs.scheduler`: the single-dataset command run as its
own process (``python -m mi_claygs.optimize DATASET --out ROOT/<name> <the other options> -q``;
a fresh Dr.Jit state per run, the same code path as one run), so a run writes, resumes
(``--resume``) and refuses to overwrite (``--force``) exactly as alone. ``ROOT/summary.csv``
(and ``summary.json``) then holds one row per dataset: its status, wall time and metrics,
printed as a table too. On an existing cluster the dataset and output paths must be the same
on every worker (a shared file system).
"""

from __future__ import annotations

import csv
import io
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Sequence

#: The metrics of ``metrics.json`` the summary shows: the run's, then the floor every method must
#: beat (docs/protocol.md): both hulls' Chamfer and normal error (each metric's floor is the
#: better of the two; ``mi-claygs-compare`` takes it).
SUMMARY_METRICS = ("psnr", "ssim", "normal_mae_deg", "mesh_normal_mae_deg", "chamfer", "hull_chamfer",
                   "hull_smooth_chamfer", "hull_normal_mae_deg", "hull_smooth_normal_mae_deg")
#: ``summary.csv`` and ``summary.json`` also keep what an exact geometry scores.
RECORD_METRICS = SUMMARY_METRICS + ("truth_facets_normal_mae_deg",)


def run_names(datasets: Sequence[str]) -> list[str]:
    """A folder name per dataset (its folder's name; ``_2`` ... where names repeat)."""
    names: list[str] = []
    for d in datasets:
        base = Path(d).resolve().name or "dataset"
        name, k = base, 2
        while name in names:
            name, k = f"{base}_{k}", k + 1
        names.append(name)
    return names


def optimize_job(job: tuple[str, str, list[str]]) -> dict[str, Any]:
    """Runs one reconstruction (a scheduler job: ``(dataset, out, other options)``) as a process;
    returns its summary row."""
    dataset, out, options = job
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "mi_claygs.optimize", dataset, "--out", out,
                           "-q", *options], capture_output=True, text=True)
    row: dict[str, Any] = {"dataset": dataset, "out": out, "seconds": round(time.perf_counter() - t0, 1)}
    if proc.returncode != 0:
        lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
        row["status"] = f"failed ({proc.returncode}): {lines[-1] if lines else 'no message'}"
        return row
    row["status"] = "done"
    metrics_file = Path(out) / "metrics.json"
    if metrics_file.is_file():
        metrics = json.loads(metrics_file.read_text())
        row.update({k: metrics.get(k) for k in RECORD_METRICS})
    return row


def split_argv(argv: Sequence[str], datasets: Sequence[str]) -> list[str]:
    """``argv`` without the datasets, ``--out``, ``--scheduler``, ``--workers`` and ``-q``
    (the options every run gets as they are)."""
    out, skip = [], False
    drop_value = ("--out", "--scheduler", "--workers")
    rest = list(datasets)
    for tok in argv:
        if skip:
            skip = False
            continue
        if tok in drop_value:
            skip = True
            continue
        if any(tok.startswith(f"{o}=") for o in drop_value) or tok in ("-q", "--quiet", "--no-progress"):
            continue
        if tok in rest and not tok.startswith("-"):
            rest.remove(tok)
            continue
        out.append(tok)
    return out


def format_summary(rows: Sequence[dict[str, Any]]) -> str:
    """The rows as an aligned text table."""
    cols = ["dataset", "status", "seconds", *SUMMARY_METRICS]

    def cell(v: Any) -> str:
        if v is None:
            return "-"
        return f"{v:.4g}" if isinstance(v, float) else str(v)
    table = [cols] + [[cell(r.get(c)) if c != "dataset" else Path(r["dataset"]).name for c in cols]
                      for r in rows]
    widths = [max(len(t[k]) for t in table) for k in range(len(cols))]
    return "\n".join("  ".join(t[k].ljust(widths[k]) for k in range(len(cols))) for t in table)


def write_summary(root: Path, rows: Sequence[dict[str, Any]]) -> None:
    """``ROOT/summary.csv`` and ``ROOT/summary.json``, atomically."""
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=["dataset", "out", "status", "seconds", *RECORD_METRICS],
                       extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    root.mkdir(parents=True, exist_ok=True)
    for name, text in (("summary.csv", buf.getvalue()), ("summary.json", json.dumps(list(rows), indent=1))):
        tmp = root / f".{name}.tmp{os.getpid()}"
        tmp.write_text(text)
        os.replace(tmp, root / name)


def run_many(datasets: Sequence[str], root: str | os.PathLike, options: Sequence[str], *,
             scheduler: str = "local", workers: int = 1, progress: bool = True) -> list[dict[str, Any]]:
    """Reconstructs every dataset into ``root/<name>`` and writes the summary.

    Args:
        datasets: dataset folders.
        root: where the run folders and the summary go.
        options: the other command-line options, given to every run.
        scheduler, workers: where the runs go (:mod:`mi_claygs.scheduler`).
        progress: a progress bar over finished runs.

    Returns:
        One summary row per dataset, in the order given.
    """
    from .scheduler import run_jobs

    root = Path(root)
    jobs = [(str(Path(d).resolve()), str((root / n).resolve()), list(options))
            for d, n in zip(datasets, run_names(datasets))]
    rows = run_jobs(optimize_job, jobs, spec=scheduler, workers=workers, progress=progress,
                    desc="datasets", unit="run")
    write_summary(root, rows)
    return rows
