"""What an export reads from a run's folder: the mesh, the surfels and their materials, the
learned environment, the settings the run rendered with, and its dataset's cameras."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..data.cameras import Camera
from ..parameters import DEFAULTS, STARTS
from ..surfels import SurfelSet

#: The material attributes an export bakes.
MATERIALS = ("albedo", "metallic", "roughness")


class ExportError(ValueError):
    """The run cannot be exported (named, with the fix)."""


class NoMaterialsError(ExportError):
    """The run's surfels hold no learned materials."""


@dataclass
class RunAssets:
    """A finished run, ready to export.

    Attributes:
        folder: the run's folder.
        mesh: its ``mesh.ply`` (a ``trimesh.Trimesh``).
        surfels: its ``surfels.ply``.
        env_path: its ``env.exr`` (Mitsuba's envmap frame, as the run rendered it).
        cameras: the training cameras (full resolution), ``[]`` if the dataset is not found.
        test_cameras: the test cameras (may be empty).
        max_hits, kappa: the run's hit budget and Gaussian cut-off.
        dataset: the dataset folder, if found.
        notes: what was not found, for the report.
    """

    folder: Path
    mesh: object
    surfels: SurfelSet
    env_path: Path
    cameras: list[Camera]
    test_cameras: list[Camera]
    max_hits: int = 128
    kappa: float = 3.0
    dataset: Path | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def radius(self) -> float:
        """Half the diagonal of the mesh's bounding box."""
        lo, hi = np.asarray(self.mesh.bounds, np.float64)
        return float(0.5 * np.linalg.norm(hi - lo))


def check_materials(surfels: SurfelSet, source: str) -> None:
    """Refuses surfels whose materials were never learned.

    Raises:
        NoMaterialsError: every surfel holds the defaults (a surfel file without albedo,
            metallic and roughness: a 2DGS or clay-only model) or the optimiser's start values
            (a run whose reflective branch never trained).
    """
    values = {"albedo": surfels.albedo, "metallic": surfels.metallic, "roughness": surfels.roughness}

    def all_at(table: dict[str, float]) -> bool:
        return all(np.allclose(values[k], table[k], atol=1e-6) for k in MATERIALS)

    if all_at(DEFAULTS):
        raise NoMaterialsError(
            f"{source}: the surfels carry no learned materials (every surfel has the default albedo "
            f"{DEFAULTS['albedo']}, metallic {DEFAULTS['metallic']}, roughness {DEFAULTS['roughness']}: "
            f"a 2DGS or clay-only model); export a run whose reflective branch trained on photos "
            f"(mi-claygs-optimize), or use mesh.ply alone for the geometry")
    if all_at(STARTS):
        raise NoMaterialsError(
            f"{source}: the surfels' materials are still the optimiser's starting values (albedo "
            f"{STARTS['albedo']}, metallic {STARTS['metallic']}, roughness {STARTS['roughness']}): the "
            f"reflective branch never trained (a clay-only run); train with photos, or use mesh.ply "
            f"alone for the geometry")


def _dataset_folder(folder: Path, config, dataset: str | Path | None) -> Path | None:
    from ..train.inputs import DEFAULT_DATA

    if dataset is not None:
        path = Path(dataset)
        if not path.exists():
            raise ExportError(f"--dataset {str(path)!r} does not exist")
        return path
    named = Path(config.data.dataset) if config is not None and config.data.dataset else DEFAULT_DATA
    for candidate in (named, folder / named, folder.parent / named):
        if candidate.exists():
            return candidate
    return None


def load_run(folder: str | Path, *, dataset: str | Path | None = None,
             need_cameras: bool = True) -> RunAssets:
    """Reads a finished run's folder (see :class:`RunAssets`).

    Args:
        folder: the run's ``--out``.
        dataset: its dataset (default: the one its ``config.toml`` names).
        need_cameras: refuse a run whose dataset (its cameras) cannot be found.

    Raises:
        ExportError: a file is missing or half-written, or the dataset is not found.
        NoMaterialsError: see :func:`check_materials`.
    """
    import trimesh

    from ..data.loaders import load_dataset
    from ..train import run_folder
    from ..train.config_io import load_toml

    folder = Path(folder)
    if not folder.is_dir():
        raise ExportError(f"run folder {str(folder)!r} does not exist; give the --out of a "
                          f"finished mi-claygs-optimize run")
    try:
        run_folder.check_complete(folder)
    except run_folder.RunFolderError as e:
        raise ExportError(str(e)) from None
    for name in ("mesh.ply", "surfels.ply", "env.exr"):
        if not (folder / name).is_file():
            raise ExportError(f"{str(folder / name)!r} is missing: export needs a finished run's "
                              f"mesh.ply, surfels.ply and env.exr (run mi-claygs-optimize to the end, "
                              f"or --resume it)")
    surfels = SurfelSet.load_ply(folder / "surfels.ply")
    check_materials(surfels, str(folder / "surfels.ply"))
    try:
        mesh = trimesh.load(folder / "mesh.ply", force="mesh", process=False)
    except Exception as e:   # trimesh raises several types
        raise ExportError(f"{str(folder / 'mesh.ply')!r} is not a readable mesh ({e}); run the "
                          f"optimiser again with --force") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ExportError(f"{str(folder / 'mesh.ply')!r} has no faces: the run's surfels fused to "
                          f"no surface, so there is nothing to export")
    config = load_toml(folder / "config.toml") if (folder / "config.toml").is_file() else None
    assets = RunAssets(folder=folder, mesh=mesh, surfels=surfels, env_path=folder / "env.exr",
                       cameras=[], test_cameras=[])
    if config is not None:
        assets.max_hits, assets.kappa = int(config.render.max_hits), float(config.model.kappa)
    path = _dataset_folder(folder, config, dataset)
    if path is None:
        if need_cameras:
            raise ExportError(f"{str(folder)!r}: its dataset "
                              f"({config.data.dataset if config is not None and config.data.dataset else 'data/default'}) "
                              f"is not found: give it with --dataset PATH (its cameras are the "
                              f"scene's sensors and the bake's views), or --sampling nearest")
        assets.notes.append("dataset not found: no training cameras")
        return assets
    data = load_dataset(path)
    assets.dataset = path
    assets.cameras = [v.camera for v in data.train]
    assets.test_cameras = [v.camera for v in data.test]
    return assets
