"""A run's folder (``--out``): checked before any work, cleared of an earlier run's results by
``--force``, and a manifest that tells a finished set of outputs from a half-written one.

``run.json`` is written when a run starts (``"outputs": "pending"``) and marked ``"complete"``
with the list of outputs once :func:`~mi_claygs.train.outputs.write_outputs` has written them
all, so a folder never passes for finished while it mixes runs or lacks files:
``mi_claygs.evaluate`` refuses one whose outputs are pending, or older than its run.
"""

from __future__ import annotations

import json
import os
import shutil
import time
import uuid
from pathlib import Path
from typing import Any

#: The manifest's file name.
MANIFEST = "run.json"
#: What the optimiser's output phase writes (files and the ``renders`` folder).
OUTPUTS = ("surfels.ply", "env.exr", "clay_light.exr", "mesh.ply", "renders", "metrics.json",
           "history.csv", "curves.png", "summary.png")
#: Everything a run writes into its folder.
RUN_FILES = ("config.toml", "checkpoint.npz", MANIFEST) + OUTPUTS


class RunFolderError(ValueError):
    """A run folder cannot be written, or holds outputs that do not belong together."""


def check_writable(out: Path) -> None:
    """Refuses ``--out`` before any work: a file, or a place this user cannot write."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise RunFolderError(f"--out {str(out)!r} is a file; give a folder (it is created if missing)")
    parent = out
    while not parent.exists():
        parent = parent.parent
    if not os.access(parent, os.W_OK | os.X_OK):
        raise RunFolderError(f"--out {str(out)!r}: {str(parent)!r} is not writable by this user; "
                             f"choose another --out")


def clear(out: Path) -> list[str]:
    """Removes what an earlier run wrote into ``out`` (``--force``), so that the new run's files
    never stand beside the old run's; returns the names removed."""
    removed = []
    for name in RUN_FILES:
        p = Path(out) / name
        if p.is_dir():
            shutil.rmtree(p)
        elif p.exists():
            p.unlink()
        else:
            continue
        removed.append(name)
    return removed


def _write(out: Path, manifest: dict[str, Any]) -> None:
    tmp = Path(out) / (MANIFEST + ".tmp")
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, Path(out) / MANIFEST)


def read(out: Path) -> dict[str, Any] | None:
    """The manifest of ``out``, or ``None`` (a folder from an older mi_claygs, or no run)."""
    p = Path(out) / MANIFEST
    if not p.is_file():
        return None
    try:
        return json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise RunFolderError(f"{str(p)!r} is unreadable ({e}); delete it, or run again with --force") from None


def start(out: Path, *, resume: bool) -> dict[str, Any]:
    """Marks the outputs of ``out`` pending: a new run gets a new id; a resumed one keeps its own."""
    old = read(out) if resume else None
    manifest = {"run": (old or {}).get("run") or uuid.uuid4().hex, "started": (old or {}).get("started", time.time()),
                "outputs": "pending"}
    _write(out, manifest)
    return manifest


def finish(out: Path) -> None:
    """Marks the outputs of ``out`` complete, with the list of those written."""
    manifest = read(out) or {"run": uuid.uuid4().hex, "started": time.time()}
    manifest.update(outputs="complete", files=[n for n in OUTPUTS if (Path(out) / n).exists()],
                    finished=time.time())
    _write(out, manifest)


def missing(out: Path) -> list[str]:
    """The outputs not (yet) in ``out`` (the shaded clay's own light is optional)."""
    return [n for n in OUTPUTS if n != "clay_light.exr" and not (Path(out) / n).exists()]


def check_complete(out: Path, *, resume_hint: str = "") -> None:
    """Refuses a folder whose outputs are half-written or older than its run (files of another
    run). A folder without a manifest passes (written by an older mi_claygs, or by hand)."""
    manifest = read(out)
    if manifest is None:
        return
    hint = resume_hint or "run the optimiser again on it with --resume to complete them"
    if manifest.get("outputs") != "complete":
        raise RunFolderError(f"{str(out)!r}: the run's outputs are incomplete (missing: "
                             f"{', '.join(missing(out)) or 'none, but not all were rewritten'}); {hint}")
    started = float(manifest.get("started", 0.0))
    stale = [n for n in manifest.get("files", []) if (Path(out) / n).exists()
             and (Path(out) / n).stat().st_mtime < started - 1.0]
    if stale:
        raise RunFolderError(f"{str(out)!r}: {', '.join(stale)} predate the run that wrote the rest "
                             f"(files of two runs); run again with --force")
