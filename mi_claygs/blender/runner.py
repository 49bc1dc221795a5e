"""Finding a Blender, setting one up, and running Cycles jobs in a subprocess.

A Blender is either a ``blender`` executable (run as ``blender -b --factory-startup --python
SCRIPT -- JOB``) or a Python interpreter that can ``import bpy`` (PyPI's ``bpy`` 5.x wheels need
Python 3.11 and numpy < 2, so they live in their own virtual environment, by default
:data:`DEFAULT_VENV`; :func:`setup_blender` makes it).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

#: Where ``--setup-blender`` (``setup.d/blender.sh``) puts the ``bpy`` virtual environment.
DEFAULT_VENV = Path("~/.cache/mi_claygs/blender-venv")
#: The PyPI requirement it installs (5.0.x needs Python 3.11 and numpy < 2).
BPY_REQUIREMENT = "bpy==5.0.1"
#: Python versions the ``bpy`` wheels of :data:`BPY_REQUIREMENT` exist for.
BPY_PYTHON = (3, 11)
#: The script Blender runs.
SCRIPT = Path(__file__).with_name("cycles_script.py")
#: How to get a Blender, for the message when none is found.
INSTALL_HINT = ("install one with `mi-claygs-validate --setup-blender` (or `bash setup.sh --with "
                "blender`: PyPI's bpy in ~/.cache/mi_claygs/blender-venv), or pass --blender "
                "PATH to a `blender` executable or to a Python that can `import bpy`")


class BlenderError(RuntimeError):
    """No usable Blender, or a Cycles render failed."""


@dataclass(frozen=True)
class Blender:
    """A Blender to run.

    Attributes:
        path: the executable.
        kind: ``'python'`` (a Python with ``bpy``) or ``'blender'`` (the application).
        version: Blender's version string.
    """

    path: str
    kind: str
    version: str = ""

    def command(self, job: Path) -> list[str]:
        """The command line that renders ``job``."""
        if self.kind == "python":
            return [self.path, str(SCRIPT), str(job)]
        return [self.path, "-b", "--factory-startup", "--python", str(SCRIPT), "--", str(job)]


def venv_path() -> Path:
    """The ``bpy`` venv: ``$MI_CLAYGS_BLENDER_VENV`` if set, else :data:`DEFAULT_VENV`."""
    return Path(os.environ.get("MI_CLAYGS_BLENDER_VENV") or DEFAULT_VENV).expanduser()


def _probe(path: str, kind: str, timeout: float = 120.0) -> str | None:
    """Blender's version from ``path`` run as ``kind``, or ``None`` if it does not run."""
    if kind == "python":
        cmd = [path, "-c", "import bpy; print('MI_CLAYGS_VERSION', bpy.app.version_string)"]
    else:
        cmd = [path, "-b", "--factory-startup", "--python-expr",
               "import bpy; print('MI_CLAYGS_VERSION', bpy.app.version_string)"]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except (OSError, subprocess.TimeoutExpired):
        return None
    for line in res.stdout.splitlines():
        if line.startswith("MI_CLAYGS_VERSION"):
            return line.split(None, 1)[1].strip()
    return None


def _kind_of(path: str) -> str:
    return "blender" if Path(path).name.lower().startswith("blender") else "python"


def find_blender(spec: str = "auto") -> Blender:
    """The Blender named by ``spec``: ``'auto'`` (the ``bpy`` venv of :func:`venv_path`, then
    ``blender`` on ``PATH``) or a path to either kind.

    Raises:
        BlenderError: none found or it does not run; the message says how to install one.
    """
    if spec != "auto":
        path = shutil.which(spec) or (spec if Path(spec).is_file() else None)
        if path is None:
            raise BlenderError(f"--blender {spec!r}: no such file; {INSTALL_HINT}")
        kind = _kind_of(path)
        version = _probe(path, kind)
        if version is None:
            what = ("cannot `import bpy`" if kind == "python" else "does not run Blender's Python")
            raise BlenderError(f"--blender {spec!r} {what}; {INSTALL_HINT}")
        return Blender(path, kind, version)
    tried = []
    venv_python = venv_path() / "bin" / "python"
    candidates = [(str(venv_python), "python")] if venv_python.is_file() else []
    tried.append(str(venv_python))
    exe = shutil.which("blender")
    if exe:
        candidates.append((exe, "blender"))
    tried.append("blender on PATH")
    for path, kind in candidates:
        version = _probe(path, kind)
        if version is not None:
            return Blender(path, kind, version)
    raise BlenderError(f"no Blender found (tried {', '.join(tried)}); {INSTALL_HINT}")


def _python_311() -> str | None:
    """A Python 3.11 to make the ``bpy`` venv with (this one, pyenv's, or ``python3.11``)."""
    if sys.version_info[:2] == BPY_PYTHON:
        return sys.executable
    for cand in ("python3.11", str(Path("~/.pyenv/versions/3.11.7/bin/python3").expanduser()),
                 "/root/.pyenv/versions/3.11.7/bin/python3"):
        path = shutil.which(cand) or (cand if Path(cand).is_file() else None)
        if path:
            return path
    return None


def setup_blender(venv: Path | None = None, *, log: Callable[[str], None] = print) -> Blender:
    """Makes the ``bpy`` venv (idempotent): ``python3.11 -m venv``, then ``pip install
    'numpy<2' bpy``. About 400 MB; the system libraries bpy loads come from
    ``setup.d/blender.sh`` (as root).

    Raises:
        BlenderError: no Python 3.11, or pip failed (its last lines in the message).
    """
    venv = (venv or venv_path()).expanduser()
    python = venv / "bin" / "python"
    if python.is_file() and _probe(str(python), "python"):
        blender = Blender(str(python), "python", _probe(str(python), "python") or "")
        log(f"Blender {blender.version} already set up in {venv}")
        return blender
    base = _python_311()
    if base is None:
        raise BlenderError("PyPI's bpy needs Python 3.11 and none was found (tried python3.11 "
                           "and pyenv's 3.11.7); install one, or pass --blender PATH")
    t0 = time.time()
    if not python.is_file():
        log(f"creating {venv} with {base}")
        venv.parent.mkdir(parents=True, exist_ok=True)
        subprocess.run([base, "-m", "venv", str(venv)], check=True)
    log(f"pip install 'numpy<2' {BPY_REQUIREMENT} into {venv} (about 400 MB)")
    res = subprocess.run([str(python), "-m", "pip", "install", "-q", "--disable-pip-version-check",
                          "numpy<2", BPY_REQUIREMENT], capture_output=True, text=True)
    if res.returncode != 0:
        tail = " | ".join(res.stderr.strip().splitlines()[-3:])
        raise BlenderError(f"pip could not install {BPY_REQUIREMENT} into {venv}: {tail}")
    version = _probe(str(python), "python")
    if version is None:
        raise BlenderError(f"{python} installed bpy but cannot import it (missing system "
                           f"libraries? run `bash setup.d/blender.sh` as root)")
    log(f"Blender {version} ready in {venv} ({time.time() - t0:.0f} s)")
    return Blender(str(python), "python", version)


def run_job(blender: Blender, job: Path, *, on_render: Callable[[str], None] | None = None,
            timeout: float | None = None) -> float:
    """Runs the Cycles job ``job`` (see :mod:`cycles_script`) and returns its wall seconds.

    Args:
        blender: from :func:`find_blender`.
        job: the job JSON.
        on_render: called with each finished output path (progress).
        timeout: seconds before the render is killed.

    Raises:
        BlenderError: Blender failed; the script's one-line error and Blender's last lines.
    """
    t0 = time.time()
    # One pipe for both streams: a full stderr pipe nobody reads would stall Blender.
    proc = subprocess.Popen(blender.command(job), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, bufsize=1)
    lines: list[str] = []
    error = None
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            line = line.rstrip("\n")
            if line.startswith("MI_CLAYGS_RENDERED") and on_render is not None:
                on_render(line.split(None, 1)[1])
            elif line.startswith("MI_CLAYGS_ERROR"):
                error = line.split(None, 1)[1] if " " in line else line
            else:
                lines = (lines + [line])[-20:]
            if timeout is not None and time.time() - t0 > timeout:
                proc.kill()
                raise BlenderError(f"Cycles ran past {timeout:.0f} s on {job}; use fewer views "
                                   f"or samples")
        rc = proc.wait()
    except BaseException:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        raise
    if rc != 0 or error:
        tail = " | ".join(ln for ln in lines[-3:] if ln.strip())
        raise BlenderError(f"Cycles failed on {job} ({error or f'exit status {rc}'}): {tail}")
    return time.time() - t0


def read_render(path: Path) -> np.ndarray:
    """The ``Combined`` layer of a multilayer EXR that :mod:`cycles_script` wrote: ``[H, W, 4]``
    premultiplied linear RGBA."""
    import OpenEXR

    with OpenEXR.File(str(path), separate_channels=True) as f:
        ch = {name: np.asarray(c.pixels, np.float32) for name, c in f.channels().items()}
    found = []
    for s in "RGBA":
        match = [k for k in ch if k.endswith("Combined." + s) or k == s]
        if not match:
            raise BlenderError(f"{path}: no Combined.{s} channel (channels: {sorted(ch)})")
        found.append(ch[match[0]])
    return np.stack(found, -1)
