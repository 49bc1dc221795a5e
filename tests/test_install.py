"""A regular (non-editable) install works from any folder, the checkout's root included.

Builds the wheel from a copy of the files a wheel is built from, installs it into a throwaway
virtual environment that reuses this Python's packages (Mitsuba, Dr.Jit, ...) but not the
editable install of this checkout, then imports, registers and renders from outside the
checkout and from inside a copy of it (where the source folder ``mi_claygs/`` shadows the
installed package), and runs every console script's ``--help``. About 20-40 s.
"""

from __future__ import annotations

import os
import shutil
import site
import subprocess
import tomllib
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: What the wheel is built from (the layout users asked for: package, plugins, scenes).
SOURCES = ("pyproject.toml", "README.md", "mi_claygs", "plugins", "scenes")

PROBE = """
import sys
import mitsuba as mi
import mi_claygs
from mi_claygs.resources import scene_names, scene_path
print("package", mi_claygs.__file__)
mi_claygs.set_variant("llvm_ad_rgb")
import mi_claygs.plugins
print("plugins", mi_claygs.plugins.__file__)
for name in scene_names():
    scene = mi.load_file(str(scene_path(name)), res=8)
    mi.render(scene, spp=1)
    print("rendered", name)
"""


def _run(cmd: list[str], cwd: Path, env: dict[str, str]) -> str:
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, f"{' '.join(cmd)} (in {cwd}) failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return r.stdout


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(python, bin folder, a copy of the checkout) of a venv with the wheel installed."""
    tmp = tmp_path_factory.mktemp("install")
    src = tmp / "checkout"
    src.mkdir()
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info", "build")
    for name in SOURCES:
        p = ROOT / name
        (shutil.copytree(p, src / name, ignore=ignore) if p.is_dir() else shutil.copy2(p, src / name))
    env_dir = tmp / "venv"
    venv.EnvBuilder(with_pip=True, system_site_packages=False).create(env_dir)
    py = env_dir / "bin" / "python"
    # This Python's packages, as a plain path: its .pth files (the editable install's finder
    # among them) are not run, so only the wheel can provide mi_claygs.
    purelib = _run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                   tmp, dict(os.environ)).strip()
    Path(purelib, "host_packages.pth").write_text("\n".join(site.getsitepackages()) + "\n")
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    r = subprocess.run([str(py), "-m", "pip", "install", "-q", "--no-deps", str(src)], cwd=tmp,
                       env=env, capture_output=True, text=True, timeout=600)
    if r.returncode != 0 and "No matching distribution found for setuptools" in r.stderr:
        pytest.skip("pip cannot fetch the build backend (setuptools) for an isolated build: no index")
    assert r.returncode == 0, r.stderr[-3000:]
    return py, env_dir / "bin", src, env


def test_the_wheel_works_outside_the_checkout(installed, tmp_path):
    py, _, _, env = installed
    out = _run([str(py), "-c", PROBE], tmp_path, env)
    site_dir = str(Path(py).parents[1])
    assert f"package {site_dir}" in out, out
    assert f"plugins {site_dir}" in out and "/mi_claygs/plugins/__init__.py" in out, out
    for name in ("clay_sphere", "clay_torus", "glossy_torus", "metal_sphere"):
        assert f"rendered {name}" in out


def test_the_wheel_works_from_the_checkouts_root(installed):
    """Python puts the current folder first: the source mi_claygs/ (no plugins/ inside) is
    imported instead of the installed one, and must still find the plugins and the scenes."""
    py, _, src, env = installed
    out = _run([str(py), "-c", PROBE], src, env)
    assert f"package {src / 'mi_claygs' / '__init__.py'}" in out, out
    assert f"plugins {src / 'plugins' / '__init__.py'}" in out, out
    assert "rendered metal_sphere" in out
    render = _run([str(py), "-m", "mi_claygs.render", "-D", "res=8", "-o", str(src / "out"), "-q"], src, env)
    assert render == "" and (src / "out" / "overview.png").is_file()


def test_every_console_script_is_installed_and_runs_help(installed):
    _, bindir, _, env = installed
    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    from mi_claygs.cli import COMMANDS

    assert set(scripts) == {f"mi-claygs-{name}" for name in COMMANDS}
    for name in scripts:
        out = _run([str(bindir / name), "--help"], bindir, env)
        assert out.startswith(f"usage: {name} "), out[:200]
