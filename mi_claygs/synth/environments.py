"""Environment lighting: HDR files, Mitsuba's ``sunsky`` and a generated studio map.

All environments live in the Z-up world of the synthetic scenes. Equirectangular
maps are oriented like Blender's world texture: ``to_world = rotate(Z, extra) · rotate(Z, 90) ·
rotate(X, 90)`` (:func:`mi_claygs.blender.conventions.envmap_to_world`, the one place).
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from ..imageio import read_image, write_exr
from . import assets

BUILTIN = ("studio", "sunsky")


@dataclass(frozen=True)
class Environment:
    """Resolved lighting.

    Attributes:
        kind: ``'envmap'`` (an equirectangular file), ``'sunsky'`` or ``'constant'``
            (uniform white, radiance ``strength``).
        path: the EXR/HDR for ``'envmap'``.
        name: the name it was asked for (``'studio'``, ``'courtyard'``, a path).
        strength: radiance multiplier.
        rotation_deg: extra rotation about the world Z axis.
        sun_direction: unit vector towards the sun for ``'sunsky'`` (Z up).
    """

    kind: str
    name: str
    path: str | None = None
    strength: float = 1.0
    rotation_deg: float = 0.0
    sun_direction: tuple[float, float, float] = (0.48, 0.36, 0.8)

    def emitter_dict(self) -> dict:
        import mitsuba as mi

        rot = mi.ScalarTransform4f().rotate([0, 0, 1], self.rotation_deg)
        if self.kind == "constant":
            return {"type": "constant", "radiance": {"type": "rgb", "value": [self.strength] * 3}}
        if self.kind == "sunsky":
            d = np.asarray(self.sun_direction, float)
            return {"type": "sunsky", "sun_direction": (d / np.linalg.norm(d)).tolist(),
                    "sun_scale": self.strength, "sky_scale": self.strength, "to_world": rot}
        from ..blender.conventions import envmap_to_world

        return {"type": "envmap", "filename": str(self.path), "scale": self.strength,
                "to_world": mi.ScalarTransform4f(envmap_to_world(self.rotation_deg).tolist())}

    def to_json(self) -> dict:
        return asdict(self)


def studio_map(width: int = 512) -> np.ndarray:
    """A studio-like equirectangular HDR ``[width/2, width, 3]`` (linear).

    Dim grey walls with a soft vertical gradient, a darker floor, and three large
    soft boxes (key, fill, rim) plus an overhead strip: broad, smooth highlights
    that make shiny shapes readable, like a product-photography studio.
    Rows are polar angle from +Y of the map (the world's +Z after orientation).
    """
    h = width // 2
    theta = (np.arange(h) + 0.5) / h * np.pi                 # 0 = up
    phi = (np.arange(width) + 0.5) / width * 2 * np.pi
    th, ph = np.meshgrid(theta, phi, indexing="ij")
    d = np.stack([np.sin(th) * np.cos(ph), np.cos(th), np.sin(th) * np.sin(ph)], -1)
    elev = 0.5 * np.pi - th
    img = np.empty((h, width, 3), np.float32)
    wall = 0.18 + 0.10 * np.clip(np.sin(elev), 0, 1)
    img[:] = wall[..., None] * np.array([1.0, 0.98, 0.95])
    img[elev < -0.05] = np.array([0.06, 0.06, 0.065])         # floor
    boxes = [  # (azimuth deg, elevation deg, half-size deg, radiance)
        (35.0, 25.0, 18.0, (9.0, 8.8, 8.4)),    # key
        (150.0, 15.0, 22.0, (3.0, 3.1, 3.3)),   # fill
        (250.0, 35.0, 10.0, (12.0, 12.0, 12.0)),  # rim
    ]
    for az, el, half, rad in boxes:
        c = np.array([np.cos(np.radians(el)) * np.cos(np.radians(az)), np.sin(np.radians(el)),
                      np.cos(np.radians(el)) * np.sin(np.radians(az))])
        ang = np.degrees(np.arccos(np.clip(d @ c, -1, 1)))
        soft = np.clip((half - ang) / 4.0 + 0.5, 0, 1)[..., None]  # 4 degree soft edge
        img = img * (1 - soft) + soft * np.asarray(rad, np.float32)
    strip = (np.abs(np.degrees(elev) - 75.0) < 4.0) & (np.abs(np.sin(ph)) < 0.5)
    img[strip] = np.array([5.0, 5.0, 5.0])
    return img.astype(np.float32)


def resolve_environment(spec: str, *, out_dir: str | os.PathLike, strength: float = 1.0,
                        rotation_deg: float = 0.0,
                        asset_dirs: Sequence[str | os.PathLike] = ()) -> Environment:
    """Turns an ``--env`` value into an :class:`Environment`.

    Args:
        spec: ``'studio'`` (written to ``out_dir/env_studio.exr``), ``'sunsky'``, an
            EXR/HDR file, or the name of a Blender studio-light world (``'courtyard'``).
        out_dir: where generated maps (and cleaned copies of files) are written so
            the dataset can be re-rendered from its own folder.
        strength: radiance scale.
        rotation_deg: rotation about Z.
        asset_dirs: extra folders to search (see :mod:`mi_claygs.synth.assets`).

    Raises:
        ValueError: unknown name; the message lists what exists and how to get more.
    """
    out_dir = Path(out_dir)
    if spec == "sunsky":
        return Environment("sunsky", "sunsky", strength=strength, rotation_deg=rotation_deg)
    if spec == "studio":
        path = out_dir / "env_studio.exr"
        write_exr(path, studio_map())
        return Environment("envmap", "studio", str(path), strength, rotation_deg)
    src = Path(spec) if Path(spec).is_file() else assets.find_environment(spec, asset_dirs)
    if src is None:
        have = assets.available_environments(asset_dirs)
        raise ValueError(
            f"--env {spec!r}: not a built-in ({list(BUILTIN)}), not a file, and no HDR of that "
            f"name was found (available: {have or 'none'}). Get Blender's eight CC0 maps with "
            f"`apt-get download blender-data && dpkg-deb -x blender-data_*.deb "
            f"~/.cache/mi_claygs/assets`, or pass an .exr/.hdr file.")
    # Copy with tiny negatives clipped (Blender's maps have some): the dataset
    # folder then holds exactly the light it was rendered with.
    img = np.clip(read_image(src, channels=3), 0.0, None)
    path = out_dir / f"env_{src.stem}.exr"
    write_exr(path, img)
    return Environment("envmap", spec, str(path), strength, rotation_deg)
