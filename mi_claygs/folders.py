"""Folders written whole: a command builds its output in a temporary folder beside the target
and publishes it only when it is complete, so a reader never sees a half-written one."""

from __future__ import annotations

import os
import shutil
from pathlib import Path


def publish_folder(tmp: str | os.PathLike, out: str | os.PathLike) -> Path:
    """Moves the finished folder ``tmp`` to ``out``, replacing a folder already there (renamed
    aside first, then removed), and returns ``out``. ``tmp`` should lie on ``out``'s file system
    (e.g. ``out.with_name('.' + out.name + '.tmp')``) so that each rename is atomic."""
    tmp, out = Path(tmp), Path(out)
    if out.exists():
        old = out.with_name(f".{out.name}.old{os.getpid()}")
        os.replace(out, old)
        os.replace(tmp, out)
        shutil.rmtree(old, ignore_errors=True)
    else:
        out.parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp, out)
    return out
