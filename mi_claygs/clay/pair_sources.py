"""The meshes and HDR environments training pairs are rendered from (``--meshes``, ``--envs``).

A source list is a sequence of entries, each expanded here into named items:

meshes
    ``procedural`` (the synthetic scenes' four shapes), ``cgal`` (every mesh in Debian's
    ``libcgal-demo`` archive, when installed), ``pymeshfix`` (the Stanford bunny that PyPI's
    ``pymeshfix`` wheel ships, when installed), a folder (every mesh file below it, e.g. an
    Objaverse download: ``.glb .gltf .obj .ply .off .stl``), a mesh file, or any name
    :func:`mi_claygs.synth.meshes.load_mesh` knows.
environments
    ``studio`` and ``sunsky`` (built in), ``blender`` (the eight CC0 Poly Haven maps of Debian's
    ``blender-data``, when installed), a folder of ``.exr``/``.hdr`` files, a file, or a
    Blender world's name (``courtyard``).

Items are named uniquely (the name is what the manifest records and what the train/test split
is drawn over), and sorted, so a list means the same items on every machine.
"""

from __future__ import annotations

import os
import tarfile
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

from ..synth import assets
from ..synth.meshes import PROCEDURAL

#: Mesh files taken from a folder.
MESH_FILES = (".glb", ".gltf", ".obj", ".ply", ".off", ".stl")
ENV_FILES = (".exr", ".hdr")
DEFAULT_MESHES = ("procedural", "cgal", "pymeshfix")
DEFAULT_ENVS = ("studio", "blender")


class SourceError(ValueError):
    """A ``--meshes`` / ``--envs`` entry names nothing usable."""


@dataclass(frozen=True)
class Item:
    """One mesh or environment.

    Attributes:
        name: unique name (manifest, split).
        spec: what :func:`~mi_claygs.synth.meshes.load_mesh` /
            :func:`~mi_claygs.synth.environments.resolve_environment` take.
    """

    name: str
    spec: str


def cgal_mesh_names() -> list[str]:
    """Names of the meshes in CGAL's demo archive (empty when it is not installed)."""
    names = set()
    for archive in assets.mesh_archives():
        with tarfile.open(archive) as tar:
            for m in tar.getmembers():
                p = Path(m.name)
                if m.isfile() and "meshes" in p.parts and p.suffix.lower() in assets.MESH_EXTENSIONS:
                    names.add(p.stem)
    return sorted(names)


def _files(folder: Path, exts: Sequence[str]) -> list[Item]:
    out = []
    for p in sorted(folder.rglob("*")):
        if p.is_file() and p.suffix.lower() in exts:
            rel = p.relative_to(folder).with_suffix("").as_posix().replace("/", "_")
            out.append(Item(f"{folder.name}_{rel}", str(p.resolve())))
    return out


def resolve_meshes(entries: Sequence[str] | None, *, strict: bool = True) -> list[Item]:
    """Expands ``--meshes`` entries (``None``: :data:`DEFAULT_MESHES`, missing ones skipped).

    Raises:
        SourceError: an entry gives nothing (with ``strict``), or no mesh at all.
    """
    strict = strict and entries is not None
    items: list[Item] = []
    for e in entries or DEFAULT_MESHES:
        found: list[Item] = []
        if e == "procedural":
            found = [Item(n, n) for n in PROCEDURAL]
        elif e == "cgal":
            found = [Item(f"cgal_{n}", f"cgal:{n}") for n in cgal_mesh_names()]
        elif e == "pymeshfix":
            try:
                import pymeshfix
                bunny = Path(pymeshfix.__file__).parent / "examples" / "StanfordBunny.ply"
                found = [Item("pymeshfix_bunny", str(bunny))] if bunny.is_file() else []
            except ImportError:
                found = []
        elif Path(os.path.expanduser(e)).is_dir():
            found = _files(Path(os.path.expanduser(e)), MESH_FILES)
        elif Path(os.path.expanduser(e)).is_file():
            p = Path(os.path.expanduser(e)).resolve()
            found = [Item(p.stem, str(p))]
        elif assets.find_mesh(e.removeprefix("cgal:")) is not None:
            found = [Item(e.replace(":", "_"), e)]
        if not found and strict:
            raise SourceError(f"--meshes {e!r}: no mesh there (a folder of {'/'.join(MESH_FILES)} "
                              f"files, a mesh file, 'procedural', 'cgal' with Debian's "
                              f"libcgal-demo installed, or a mesh name)")
        items += found
    return _unique(items, "--meshes")


def resolve_envs(entries: Sequence[str] | None, *, strict: bool = True) -> list[Item]:
    """Expands ``--envs`` entries (``None``: :data:`DEFAULT_ENVS`, missing ones skipped).

    Raises:
        SourceError: an entry gives nothing (with ``strict``), or no environment at all.
    """
    strict = strict and entries is not None
    items: list[Item] = []
    for e in entries or DEFAULT_ENVS:
        found: list[Item] = []
        if e in ("studio", "sunsky"):
            found = [Item(e, e)]
        elif e == "blender":
            found = [Item(n if n not in ("studio", "sunsky") else f"blender_{n}",
                          str(assets.find_environment(n))) for n in assets.available_environments()]
        elif Path(os.path.expanduser(e)).is_dir():
            found = _files(Path(os.path.expanduser(e)), ENV_FILES)
        elif Path(os.path.expanduser(e)).is_file():
            p = Path(os.path.expanduser(e)).resolve()
            found = [Item(p.stem, str(p))]
        elif assets.find_environment(e) is not None:
            found = [Item(e, str(assets.find_environment(e)))]
        if not found and strict:
            raise SourceError(f"--envs {e!r}: no environment there (a folder of .exr/.hdr "
                              f"files, a file, 'studio', 'sunsky', or 'blender' with Debian's "
                              f"blender-data installed)")
        items += found
    return _unique(items, "--envs")


def _unique(items: list[Item], what: str) -> list[Item]:
    if not items:
        raise SourceError(f"{what}: nothing to render from; name a folder or file")
    by_name: dict[str, Item] = {}
    for it in items:
        name, k = it.name, 2
        while name in by_name and by_name[name].spec != it.spec:
            name, k = f"{it.name}_{k}", k + 1
        by_name[name] = Item(name, it.spec)
    return [by_name[n] for n in sorted(by_name)]
