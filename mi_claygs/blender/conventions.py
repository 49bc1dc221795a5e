"""The one place where Blender's conventions meet Mitsuba's.

Every exporter to Blender and every importer of Blender renders uses this module; nothing else
flips a Blender axis, rotates a Blender world or translates a Blender material. Each rule here
was matched, Mitsuba against Cycles, to the Cycles noise floor on this machine (DESIGN.md;
``tests/test_blender_physics.py`` pins them):

===================  ==========================================================================
cameras              Blender ``matrix_world`` is the OpenGL camera-to-world (NeRF's
                     ``transform_matrix``); Mitsuba ``to_world = matrix_world @ diag(-1, 1, -1,
                     1)`` (:class:`mi_claygs.data.cameras.Camera` does the flip); the Blender
                     camera gets ``sensor_fit='HORIZONTAL'`` and ``angle = fov_x``
environment          an equirectangular map in a Z-up world: Mitsuba ``envmap`` ``to_world =
                     rotate(Z, extra) · rotate(Z, 90°) · rotate(X, 90°)``; Blender's
                     Environment Texture unrotated, the extra rotation about Z in a Mapping node;
                     strength = Mitsuba ``scale`` = Blender Background ``Strength``;
                     Mitsuba's rows sit at θ = jπ/(H−1), Cycles' at (j+½)π/H: maps lower
                     than 512 rows are resampled for Cycles (:func:`envmap_for_cycles`)
pixel filter         a box of width 1 pixel on both sides
Cycles settings      GGX (not multiscatter GGX), no clamping, filter-glossy 0, no caustics
                     filtering, adaptive sampling and denoising off, CPU
path length          Mitsuba ``max_depth`` = Cycles ``max_bounces`` + 1
depth                Blender's Z pass is planar camera z; ours is the ray distance from the
                     camera centre (:func:`planar_to_ray_distance`)
normals              Cycles' Normal pass: world-space shading normals, as ours (Z up)
colour               scene-linear Rec.709 on both (Blender's view transform 'Standard', the
                     EXR passes linear)
materials            Principled (base colour, metallic, roughness = perceptual, alpha =
                     roughness²; ``specular`` s ↔ IOR with F0 = 0.08 s)
clay                 Blender clay (Principled, metallic 0, roughness 1, white 0.8) is
                     Lambertian in Blender 4+; Mitsuba's ``principled`` diffuse is Burley
                     (≈10% off, 43% at grazing): :func:`clay_bsdf` (Mitsuba ``diffuse``) is the
                     match, :func:`clay_bsdf_principled` the other, reported beside it
===================  ==========================================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from ..data.cameras import Camera, planar_depth_to_ray_distance, ray_distance_to_planar_depth
from ..parameters import CLAY_REFLECTANCE

#: Cycles render settings every reference render uses (a ``scene.cycles`` attribute each).
CYCLES_SETTINGS: dict[str, Any] = {
    "device": "CPU",
    "use_adaptive_sampling": False,
    "use_denoising": False,
    "sample_clamp_direct": 0.0,
    "sample_clamp_indirect": 0.0,
    "blur_glossy": 0.0,            # "Filter Glossy"
    "caustics_reflective": True,
    "caustics_refractive": True,
    "pixel_filter_type": "BOX",
    "filter_width": 1.0,
    "use_light_tree": False,
    "seed": 0,
}
#: The Principled BSDF's microfacet distribution in Cycles (multiscatter GGX is Blender's default).
PRINCIPLED_DISTRIBUTION = "GGX"
#: Blender's view transform for renders compared as linear data.
VIEW_TRANSFORM = "Standard"
#: Cycles' depth of background pixels (it writes a huge value there); we store 0.
BLENDER_BACKGROUND_DEPTH = 1e9


# --------------------------------------------------------------------------
#  Path length, cameras, environment
# --------------------------------------------------------------------------

def mitsuba_max_depth(cycles_bounces: int) -> int:
    """Mitsuba's ``max_depth`` for a Cycles ``max_bounces`` (Mitsuba counts the camera ray)."""
    return int(cycles_bounces) + 1


def cycles_bounces(max_depth: int) -> int:
    """Cycles' ``max_bounces`` for a Mitsuba ``max_depth`` (at least 0)."""
    return max(0, int(max_depth) - 1)


def blender_camera(camera: Camera) -> dict[str, Any]:
    """What the Cycles script needs of a camera: ``matrix_world`` (OpenGL camera-to-world),
    the horizontal ``angle`` in radians (``sensor_fit='HORIZONTAL'``), the image size and the
    principal point as Blender's ``shift_x``/``shift_y`` (fractions of the larger side)."""
    larger = max(camera.width, camera.height)
    return {"matrix_world": np.round(camera.c2w_opengl, 12).tolist(),
            "angle_x": 2.0 * math.atan(0.5 * camera.width / camera.K[0, 0]),
            "width": camera.width, "height": camera.height,
            "shift_x": float((0.5 * camera.width - camera.K[0, 2]) / larger),
            "shift_y": float((camera.K[1, 2] - 0.5 * camera.height) / larger)}


def camera_from_blender(matrix_world: Sequence[Sequence[float]], angle_x: float, width: int,
                        height: int) -> Camera:
    """The :class:`Camera` of a Blender camera (``sensor_fit='HORIZONTAL'``, no shift)."""
    return Camera.from_opengl(np.asarray(matrix_world, float), width, height,
                              fov_deg=math.degrees(angle_x), fov_axis="x")


def envmap_to_world(rotation_deg: float = 0.0) -> np.ndarray:
    """Mitsuba ``envmap`` ``to_world`` ``[4, 4]`` for an equirectangular map that Blender shows
    unrotated in a Z-up world, turned by ``rotation_deg`` about Z (Blender: a Mapping node's Z
    rotation of the same angle)."""
    def rot(axis: int, deg: float) -> np.ndarray:
        c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
        i, j = [(1, 2), (2, 0), (0, 1)][axis]
        m = np.eye(4)
        m[i, i], m[i, j], m[j, i], m[j, j] = c, -s, s, c
        return m
    return rot(2, rotation_deg) @ rot(2, 90.0) @ rot(0, 90.0)


def blender_world_euler(to_world: np.ndarray) -> list[float]:
    """The XYZ Euler angles (radians) of the world's Mapping node that make Blender show an
    equirectangular map as a Mitsuba ``envmap`` with this ``to_world`` ``[4, 4]`` (a rotation)
    does: the Mapping node turns the lookup direction by ``R = C · to_world⁻¹``, where ``C`` is
    :func:`envmap_to_world` (0)."""
    m = np.asarray(to_world, np.float64)[:3, :3]
    if not np.allclose(m @ m.T, np.eye(3), atol=1e-5) or np.linalg.det(m) < 0:
        raise ValueError("blender_world_euler(): the envmap's to_world must be a rotation "
                         "(no scale, no mirror)")
    r = envmap_to_world(0.0)[:3, :3] @ m.T
    y = math.asin(float(np.clip(-r[2, 0], -1.0, 1.0)))
    if abs(r[2, 0]) < 1 - 1e-9:
        x = math.atan2(r[2, 1], r[2, 2])
        z = math.atan2(r[1, 0], r[0, 0])
    else:  # gimbal lock: put it all in x
        x, z = math.atan2(-r[1, 2], r[1, 1]), 0.0
    return [x, y, z]


#: Maps at least this tall go to Blender as they are; smaller ones (a learned light: 8 x 16) are
#: resampled for Cycles' texel layout (:func:`envmap_for_cycles`).
CYCLES_ENVMAP_MIN_HEIGHT = 512


def envmap_for_cycles(image: np.ndarray) -> np.ndarray:
    """An equirectangular map ``[H, W, C]`` as Cycles must get it to show what Mitsuba's
    ``envmap`` shows.

    Mitsuba puts row ``j`` at the polar angle ``θ = j π / (H − 1)`` (the poles on the first and
    last rows), Cycles at ``(j + ½) π / H``; columns sit alike. At 1024 x 512 that is a tenth of
    a degree, at a learned 16 x 8 map eleven degrees. Maps lower than
    :data:`CYCLES_ENVMAP_MIN_HEIGHT` rows are resampled to that height (Mitsuba's bilinear
    lookup evaluated at Cycles' texel centres, the width likewise); taller ones are returned as
    they are."""
    img = np.asarray(image, np.float32)
    h, w = img.shape[:2]
    if h >= CYCLES_ENVMAP_MIN_HEIGHT or h < 2:
        return img
    ht, wt = CYCLES_ENVMAP_MIN_HEIGHT, 2 * CYCLES_ENVMAP_MIN_HEIGHT * w // (2 * h)
    # Rows: Cycles' texel centre θ → Mitsuba's fractional row θ (H − 1) / π, clamped.
    y = np.clip((np.arange(ht) + 0.5) / ht * (h - 1), 0.0, h - 1.0)
    y0 = np.minimum(np.floor(y).astype(int), h - 2)
    fy = (y - y0)[:, None, None]
    rows = img[y0] * (1 - fy) + img[y0 + 1] * fy                      # [ht, w, C]
    # Columns: both centre column i at u = (i + ½) / W: periodic bilinear at the new centres.
    x = (np.arange(wt) + 0.5) / wt * w - 0.5
    x0 = np.floor(x).astype(int)
    fx = (x - x0)[None, :, None]
    return (rows[:, x0 % w] * (1 - fx) + rows[:, (x0 + 1) % w] * fx).astype(np.float32)


# --------------------------------------------------------------------------
#  Depth
# --------------------------------------------------------------------------

def planar_to_ray_distance(depth: np.ndarray, camera: Camera,
                           hit: np.ndarray | None = None) -> np.ndarray:
    """Blender's Z pass (planar camera z) ``[H, W]`` → ray distance from the camera centre,
    0 where nothing was hit (``hit``, default: depth below :data:`BLENDER_BACKGROUND_DEPTH`)."""
    depth = np.asarray(depth, np.float64)
    hit = (depth > 0) & (depth < BLENDER_BACKGROUND_DEPTH) if hit is None else np.asarray(hit, bool)
    return np.where(hit, planar_depth_to_ray_distance(np.where(hit, depth, 0.0), camera), 0.0)


def ray_distance_to_planar(distance: np.ndarray, camera: Camera) -> np.ndarray:
    """Ray distance ``[H, W]`` → Blender's planar camera z (0 stays 0)."""
    return ray_distance_to_planar_depth(distance, camera)


# --------------------------------------------------------------------------
#  Materials
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class Principled:
    """A Principled material both renderers understand (Blender's node, Mitsuba ``principled``).

    Attributes:
        base_color: linear Rec.709 RGB in [0, 1].
        metallic: 0 .. 1.
        roughness: perceptual, 0 .. 1 (GGX alpha = roughness²) on both.
        specular: Mitsuba's specular (0.5: IOR 1.5, F0 = 0.08 · specular).
    """

    base_color: tuple[float, float, float] = (0.8, 0.8, 0.8)
    metallic: float = 0.0
    roughness: float = 0.5
    specular: float = 0.5

    def __post_init__(self) -> None:
        if len(self.base_color) != 3 or not all(0.0 <= float(c) <= 1.0 for c in self.base_color):
            raise ValueError(f"Principled: base_color={self.base_color} must be 3 values in [0, 1]")
        for k in ("metallic", "roughness", "specular"):
            if not 0.0 <= float(getattr(self, k)) <= 1.0:
                raise ValueError(f"Principled: {k}={getattr(self, k)} must be in [0, 1]")

    @property
    def ior(self) -> float:
        """The dielectric IOR Blender's Principled gets for :attr:`specular`."""
        f0 = min(max(0.08 * self.specular, 1e-6), 0.99)
        return (1.0 + math.sqrt(f0)) / (1.0 - math.sqrt(f0))

    def blender(self) -> dict[str, Any]:
        """The Cycles script's material description (Principled BSDF inputs)."""
        return {"kind": "principled", "base_color": [float(c) for c in self.base_color],
                "metallic": float(self.metallic), "roughness": float(self.roughness),
                "ior": self.ior, "specular": float(self.specular),
                "distribution": PRINCIPLED_DISTRIBUTION}

    def mitsuba(self) -> dict[str, Any]:
        """The Mitsuba ``principled`` BSDF (``mi.load_dict``)."""
        return {"type": "principled",
                "base_color": {"type": "rgb", "value": [float(c) for c in self.base_color]},
                "metallic": float(self.metallic), "roughness": float(self.roughness),
                "specular": float(self.specular)}


#: Blender's clay (the paper's clay targets): Principled, metallic 0, roughness 1, white.
BLENDER_CLAY = Principled((CLAY_REFLECTANCE,) * 3, metallic=0.0, roughness=1.0)


def clay_bsdf(reflectance: float = CLAY_REFLECTANCE) -> dict[str, Any]:
    """The Mitsuba material that matches Blender's clay: Lambertian ``diffuse``.

    The ``rendered`` clay source and ``mi-claygs-synth`` render clay with it.
    """
    return {"type": "diffuse", "reflectance": {"type": "rgb", "value": [float(reflectance)] * 3}}


def clay_bsdf_principled(reflectance: float = CLAY_REFLECTANCE) -> dict[str, Any]:
    """Mitsuba's own ``principled`` at Blender's clay settings (Burley diffuse): the mismatch
    ``mi-claygs-validate`` reports beside :func:`clay_bsdf`."""
    return Principled((reflectance,) * 3, metallic=0.0, roughness=1.0).mitsuba()


def diffuse_blender(reflectance: Sequence[float]) -> dict[str, Any]:
    """The Cycles script's description of a Diffuse BSDF (Mitsuba ``diffuse``'s twin)."""
    return {"kind": "diffuse", "base_color": [float(c) for c in reflectance]}


def conductor_to_principled(reflectance: Sequence[float], roughness: float = 0.0) -> Principled:
    """A Mitsuba ``conductor``/``roughconductor`` as the Principled metal Blender renders
    (``reflectance`` = specular_reflectance as F0; ``roughness`` = sqrt(alpha))."""
    rgb = tuple(float(np.clip(c, 0.0, 1.0)) for c in reflectance)
    return Principled(rgb, metallic=1.0, roughness=float(np.clip(roughness, 0.0, 1.0)))
