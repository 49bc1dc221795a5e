"""Optional offline assets: Debian's CC0 HDR environments and CGAL's demo meshes.

Neither is needed (the built-in meshes and environments always work); when
present they are found by name, e.g. ``--env courtyard`` or ``--mesh armadillo``.

Getting them without root (any Debian/Ubuntu machine with the package lists)::

    mkdir -p ~/.cache/mi_claygs/assets && cd /tmp
    apt-get download blender-data libcgal-demo
    dpkg-deb -x blender-data_*.deb  ~/.cache/mi_claygs/assets
    dpkg-deb -x libcgal-demo_*.deb  ~/.cache/mi_claygs/assets

(``apt-get install blender-data libcgal-demo`` puts them under ``/usr/share``
instead, which is searched too.) ``blender-data`` brings eight 1024x512 Poly Haven
equirectangular EXRs (``city courtyard forest interior night studio sunrise
sunset``) in ``usr/share/blender/datafiles/studiolights/world/``;
``libcgal-demo`` brings ``usr/share/doc/libcgal-dev/data.tar.gz`` with ~140 OFF
meshes (``armadillo``, ``bunny00``, ``cow``, ``elephant``, ``knot1`` ...), read
straight from the archive.
"""

from __future__ import annotations

import os
import tarfile
from pathlib import Path
from typing import Iterable, Sequence

#: Roots searched for assets, after any the caller passes (``--assets``).
DEFAULT_ASSET_ROOTS: tuple[str, ...] = ("/", "~/.cache/mi_claygs/assets")
#: Where, below a root, each package puts its files.
ENV_SUBDIRS: tuple[str, ...] = ("usr/share/blender/datafiles/studiolights/world",
                                "usr/share/blender/*/datafiles/studiolights/world")
MESH_ARCHIVES: tuple[str, ...] = ("usr/share/doc/libcgal-dev/data.tar.gz",
                                  "usr/share/doc/libcgal-demo/data.tar.gz")
MESH_EXTENSIONS: tuple[str, ...] = (".off", ".ply", ".obj", ".stl")


def asset_roots(extra: Sequence[str | os.PathLike] = ()) -> list[Path]:
    """The folders searched: ``extra`` first, then :data:`DEFAULT_ASSET_ROOTS`."""
    return [Path(os.path.expanduser(str(r))) for r in (*extra, *DEFAULT_ASSET_ROOTS)]


def _globs(roots: Iterable[Path], patterns: Iterable[str]) -> list[Path]:
    out = []
    for root in roots:
        for pat in patterns:
            out.extend(sorted(root.glob(pat)))
    return out


def environment_dirs(extra: Sequence[str | os.PathLike] = ()) -> list[Path]:
    """Existing ``studiolights/world`` folders (also ``extra`` folders themselves)."""
    roots = asset_roots(extra)
    return [p for p in [*map(Path, extra), *_globs(roots, ENV_SUBDIRS)] if p.is_dir()]


def find_environment(name: str, extra: Sequence[str | os.PathLike] = ()) -> Path | None:
    """The EXR/HDR called ``name`` in the asset folders, or ``None``."""
    for folder in environment_dirs(extra):
        for ext in (".exr", ".hdr"):
            if (folder / f"{name}{ext}").is_file():
                return folder / f"{name}{ext}"
    return None


def available_environments(extra: Sequence[str | os.PathLike] = ()) -> list[str]:
    return sorted({p.stem for d in environment_dirs(extra) for p in d.iterdir()
                   if p.suffix.lower() in (".exr", ".hdr")})


def mesh_archives(extra: Sequence[str | os.PathLike] = ()) -> list[Path]:
    return [p for p in _globs(asset_roots(extra), MESH_ARCHIVES) if p.is_file()]


def find_mesh(name: str, extra: Sequence[str | os.PathLike] = (),
              cache: str | os.PathLike = "~/.cache/mi_claygs/meshes") -> Path | None:
    """A mesh file called ``name`` (any of :data:`MESH_EXTENSIONS`), or ``None``.

    Looks in the ``extra`` folders (recursively), then inside CGAL's
    ``data.tar.gz``; a mesh found in an archive is extracted to ``cache`` once.
    """
    for folder in map(Path, extra):
        if folder.is_dir():
            for ext in MESH_EXTENSIONS:
                hits = sorted(folder.rglob(f"{name}{ext}"))
                if hits:
                    return hits[0]
    cache_dir = Path(os.path.expanduser(str(cache)))
    for archive in mesh_archives(extra):
        for ext in MESH_EXTENSIONS:
            target = cache_dir / f"{name}{ext}"
            if target.is_file():
                return target
        with tarfile.open(archive) as tar:
            for member in tar.getmembers():
                p = Path(member.name)
                if member.isfile() and p.stem == name and p.suffix.lower() in MESH_EXTENSIONS \
                        and "meshes" in p.parts:
                    cache_dir.mkdir(parents=True, exist_ok=True)
                    target = cache_dir / p.name
                    tmp = target.with_name(target.name + f".tmp{os.getpid()}")
                    with tar.extractfile(member) as src, open(tmp, "wb") as dst:
                        dst.write(src.read())
                    os.replace(tmp, target)
                    return target
    return None
