"""The surfel parameter set: initialisation and PLY I/O.

:class:`SurfelSet` is the variant-independent (NumPy) form of a model of 2D
Gaussian surfels. The Mitsuba shape plugin ``surfels``
(:mod:`mi_claygs.shape`) holds the same quantities as Dr.Jit arrays; this
module is where they are created, validated, read and written.

Stored quantities and their parameterisation (the same in memory, in the
shape's ``mi.traverse`` parameters and in the PLY file):

=================  ============  =====================================================
name               shape         meaning
=================  ============  =====================================================
``centers``        [N, 3]        surfel centre p (world space)
``quaternions``    [N, 4]        rotation (w, x, y, z), normalised on use; t_u, t_v
                                 are the first two columns of its matrix, the normal
                                 the third
``log_scales``     [N, 2]        log s_u, log s_v (the 2DGS convention)
``opacity_logits`` [N]           logit of the opacity (the 2DGS convention)
``sh``             [N, K, 3]     radiance SH (2DGS ``f_dc``/``f_rest``), K=(d+1)^2
``albedo``         [N, 3]        base colour in [0, 1] (linear)
``metallic``       [N]           in [0, 1]
``roughness``      [N]           in [0, 1]
``clay``           [N, 3]        view-independent clay colour in [0, 1] (linear); the
                                 forward-shaded clay's per-surfel reflectance (the mean
                                 of the three) with ``clay_albedo="surfels"``
``ind_sh``         [N, K', 3]    indirect-light SH colour l_ind, K'=(d'+1)^2
=================  ============  =====================================================

PLY layout
----------
A binary little-endian ``vertex`` element of float32 properties. The 2DGS
layout comes first, so files written by the official 2DGS code open here and
ours open in 3DGS/2DGS viewers::

    x y z nx ny nz f_dc_0 f_dc_1 f_dc_2 f_rest_0 ... f_rest_{3(K-1)-1}
    opacity scale_0 scale_1 rot_0 rot_1 rot_2 rot_3

``f_rest`` is channel-major as in 3DGS: all R coefficients 1..K-1, then G,
then B. ``nx ny nz`` hold the surfel normal (2DGS writes zeros; readers ignore
it). Our extras follow::

    albedo_0..2 metallic roughness clay_0..2 ind_0 ... ind_{3K'-1}

``ind_*`` is channel-major like ``f_rest`` (R coefficients 0..K'-1, then G,
then B). A file without the extras (a plain 2DGS model) loads with the
defaults of :data:`DEFAULTS` and black indirect light. 3DGS viewers (SuperSplat, the SIBR viewer)
expect a third scale: they read ``scale_2`` as missing and most treat the
splat as flat; for viewers that insist, write with ``flat_scale=True`` to add
``scale_2 = log(1e-6)`` (ignored on read).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

#: SH basis constant of degree 0 (Y_0^0).
SH_C0 = 0.28209479177387814

#: Values given to the reflective/clay attributes a plain 2DGS file lacks.
DEFAULTS: dict[str, float] = {
    "albedo": 0.5,
    "metallic": 0.0,
    "roughness": 0.5,
    "clay": 0.8,
}

_REQUIRED_2DGS = ("x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity",
                  "scale_0", "scale_1", "rot_0", "rot_1", "rot_2", "rot_3")

#: Attributes that must lie in [0, 1].
_UNIT_RANGE = ("albedo", "metallic", "roughness", "clay")


class SurfelFileError(ValueError):
    """A surfel PLY file is missing, unreadable or malformed."""


def sh_coeff_count(degree: int) -> int:
    """Number of SH coefficients per colour channel for ``degree`` (0..3)."""
    if degree not in (0, 1, 2, 3):
        raise ValueError(f"SH degree {degree!r} is not supported: use 0, 1, 2 or 3")
    return (degree + 1) ** 2


def sh_degree_of(count: int, what: str = "SH") -> int:
    """Inverse of :func:`sh_coeff_count`."""
    degree = int(round(math.sqrt(count))) - 1
    if degree < 0 or (degree + 1) ** 2 != count or degree > 3:
        raise ValueError(f"{what}: {count} coefficients per channel is not (d+1)^2 for d in 0..3")
    return degree


def _black_sh(n: int, k: int) -> np.ndarray:
    """[n, k, 3] SH coefficients of colour 0 (max(0.5 + SH, 0) = 0): untrained indirect light is black."""
    sh = np.zeros((n, k, 3), np.float32)
    sh[:, 0, :] = rgb_to_sh_dc(np.zeros(3))
    return sh


def rgb_to_sh_dc(rgb: np.ndarray) -> np.ndarray:
    """SH DC coefficient giving colour ``rgb`` (the 3DGS convention c = 0.5 + C0*f_dc)."""
    return (np.asarray(rgb, dtype=np.float32) - 0.5) / SH_C0


def opacity_of(logits: np.ndarray) -> np.ndarray:
    """Opacities in (0, 1) of opacity logits (the logistic sigmoid; float64 inside)."""
    return 1.0 / (1.0 + np.exp(-np.asarray(logits, dtype=np.float64)))


def logit_of(opacity: np.ndarray | float) -> np.ndarray:
    """Opacity logits of opacities in (0, 1): the inverse of :func:`opacity_of`."""
    o = np.asarray(opacity, dtype=np.float64)
    return np.log(o / (1.0 - o))


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices [N, 3, 3] from quaternions (w, x, y, z) [N, 4] (normalised here)."""
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    m = np.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], axis=-1)
    return m.reshape(q.shape[:-1] + (3, 3))


def _unit_rows(v: np.ndarray) -> np.ndarray:
    """Each row of ``v`` [N, 3] scaled to unit length (zero rows stay zero)."""
    return v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-12)


def quat_from_normals(normals: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
    """Quaternions [N, 4] whose third axis is ``normals`` [N, 3].

    The in-plane angle is random when ``rng`` is given, else fixed.
    """
    n = _unit_rows(np.asarray(normals, dtype=np.float64))
    z = np.array([0.0, 0.0, 1.0])
    # Rotation taking z to n: axis z x n, half-angle form (stable except n = -z).
    w = 1.0 + n @ z
    xyz = np.cross(np.broadcast_to(z, n.shape), n)
    q = np.concatenate([w[:, None], xyz], axis=1)
    flip = w < 1e-8
    q[flip] = np.array([0.0, 1.0, 0.0, 0.0])  # 180 degrees about x
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    if rng is not None:
        # Post-multiply by a rotation about the local z axis.
        half = rng.uniform(0, math.pi, size=len(n))
        qz = np.stack([np.cos(half), np.zeros_like(half), np.zeros_like(half), np.sin(half)], 1)
        q = quat_multiply(q, qz)
    return q.astype(np.float32)


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of quaternions (w, x, y, z), broadcast over rows."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, np.float64), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, np.float64), -1, 0)
    return np.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], axis=-1)


def random_quaternions(count: int, rng: np.random.Generator) -> np.ndarray:
    """Uniformly distributed random rotations [count, 4]."""
    q = rng.normal(size=(count, 4))
    return (q / np.linalg.norm(q, axis=1, keepdims=True)).astype(np.float32)


@dataclass
class SurfelSet:
    """A model of N 2D Gaussian surfels (NumPy arrays, float32); see the module doc."""

    centers: np.ndarray          # [N, 3]
    quaternions: np.ndarray      # [N, 4]
    log_scales: np.ndarray       # [N, 2]
    opacity_logits: np.ndarray   # [N]
    sh: np.ndarray               # [N, K, 3]
    albedo: np.ndarray           # [N, 3]
    metallic: np.ndarray         # [N]
    roughness: np.ndarray        # [N]
    clay: np.ndarray             # [N, 3]
    ind_sh: np.ndarray           # [N, K', 3]

    # ------------------------------------------------------------------ basics

    def __post_init__(self) -> None:
        for f in fields(self):
            setattr(self, f.name, np.ascontiguousarray(getattr(self, f.name), dtype=np.float32))
        self.validate()

    def __len__(self) -> int:
        return int(self.centers.shape[0])

    @property
    def sh_degree(self) -> int:
        """Degree of the radiance SH."""
        return sh_degree_of(self.sh.shape[1], "sh")

    @property
    def ind_degree(self) -> int:
        """Degree of the indirect-light SH."""
        return sh_degree_of(self.ind_sh.shape[1], "ind_sh")

    @property
    def scales(self) -> np.ndarray:
        """Linear scales s_u, s_v [N, 2]."""
        return np.exp(self.log_scales)

    @property
    def opacities(self) -> np.ndarray:
        """Opacities in (0, 1) [N]."""
        return opacity_of(self.opacity_logits).astype(self.opacity_logits.dtype)

    @property
    def normals(self) -> np.ndarray:
        """Unit surfel normals [N, 3] (third axis of the rotation)."""
        return quat_to_matrix(self.quaternions)[:, :, 2].astype(np.float32)

    def validate(self, source: str = "SurfelSet") -> None:
        """Checks shapes, finiteness and value ranges.

        Raises:
            ValueError: naming the attribute, the problem and the first bad surfel.
        """
        n = self.centers.shape[0] if self.centers.ndim == 2 else -1
        expect = {
            "centers": (n, 3), "quaternions": (n, 4), "log_scales": (n, 2),
            "opacity_logits": (n,), "albedo": (n, 3), "metallic": (n,),
            "roughness": (n,), "clay": (n, 3),
        }
        if n < 0 or self.centers.shape[1] != 3:
            raise ValueError(f"{source}: centers must have shape [N, 3], got {self.centers.shape}")
        for name, shape in expect.items():
            arr = getattr(self, name)
            if arr.shape != shape:
                raise ValueError(f"{source}: {name} must have shape {list(shape)}, got {list(arr.shape)}")
        for name in ("sh", "ind_sh"):
            arr = getattr(self, name)
            if arr.ndim != 3 or arr.shape[0] != n or arr.shape[2] != 3:
                raise ValueError(f"{source}: {name} must have shape [N, K, 3], got {list(arr.shape)}")
            sh_degree_of(arr.shape[1], f"{source}: {name}")
        for f in fields(self):
            arr = getattr(self, f.name)
            bad = ~np.isfinite(arr)
            if bad.any():
                idx = int(np.argwhere(bad)[0][0])
                raise ValueError(f"{source}: {f.name} has {int(bad.sum())} NaN/inf values "
                                 f"(first at surfel {idx}); fix or drop those surfels")
        qn = np.linalg.norm(self.quaternions, axis=1)
        if n and (qn < 1e-8).any():
            idx = int(np.argmin(qn))
            raise ValueError(f"{source}: quaternion of surfel {idx} is zero; rotations must be non-zero")
        for name in _UNIT_RANGE:
            arr = getattr(self, name)
            bad = (arr < 0) | (arr > 1)
            if bad.any():
                idx = int(np.argwhere(bad)[0][0])
                raise ValueError(f"{source}: {name} must lie in [0, 1], got {float(arr.flat[np.flatnonzero(bad)[0]]):g} "
                                 f"at surfel {idx}; clip it (np.clip) or re-export the model")

    def copy(self) -> "SurfelSet":
        """A deep copy."""
        return replace(self, **{f.name: getattr(self, f.name).copy() for f in fields(self)})

    def subset(self, index: np.ndarray) -> "SurfelSet":
        """The surfels selected by ``index`` (boolean mask or integer indices)."""
        return replace(self, **{f.name: getattr(self, f.name)[index] for f in fields(self)})

    def as_dict(self) -> dict[str, np.ndarray]:
        """The arrays by field name."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    # ------------------------------------------------------------ construction

    @classmethod
    def create(cls, centers: np.ndarray, *, scales: np.ndarray | float,
               quaternions: np.ndarray | None = None, normals: np.ndarray | None = None,
               opacities: np.ndarray | float = 0.5, colors: np.ndarray | None = None,
               albedo: np.ndarray | float | None = None,
               metallic: np.ndarray | float | None = None,
               roughness: np.ndarray | float | None = None,
               clay: np.ndarray | float | None = None,
               sh_degree: int = 0, ind_degree: int = 0,
               seed: int | None = 0) -> "SurfelSet":
        """Builds a surfel set from physical (activated) quantities.

        Args:
            centers: [N, 3] positions.
            scales: [N, 2], [N] or a scalar; linear, > 0.
            quaternions: [N, 4] (w, x, y, z). Exclusive with ``normals``.
            normals: [N, 3] surfel normals (orientation in the plane random).
            opacities: [N] or scalar in (0, 1).
            colors: [N, 3] radiance colour for the SH DC term (default grey).
            albedo, metallic, roughness, clay: [N(,3)] or scalars in [0, 1]
                (defaults from :data:`DEFAULTS`).
            sh_degree, ind_degree: SH degrees 0..3.
            seed: random seed for orientations (random when neither
                quaternions nor normals are given).

        Raises:
            ValueError: wrong shapes, non-positive or NaN scales, opacities
                outside (0, 1).
        """
        centers = np.asarray(centers, dtype=np.float32)
        if centers.ndim != 2 or centers.shape[1] != 3:
            raise ValueError(f"SurfelSet.create(): centers must be [N, 3], got {list(centers.shape)}")
        n = len(centers)
        rng = np.random.default_rng(seed)

        s = np.asarray(scales, dtype=np.float64)
        s = np.broadcast_to(s[..., None] if s.ndim == 1 else s, (n, 2)) if s.ndim else np.full((n, 2), float(s))
        if not np.isfinite(s).all() or (s <= 0).any():
            bad = np.argwhere(~(np.isfinite(s) & (s > 0)))[0][0]
            raise ValueError(f"SurfelSet.create(): scales must be finite and > 0, "
                             f"got {s[bad].tolist()} at surfel {int(bad)}")
        if quaternions is not None and normals is not None:
            raise ValueError("SurfelSet.create(): give quaternions or normals, not both")
        if quaternions is not None:
            q = np.asarray(quaternions, dtype=np.float32)
        elif normals is not None:
            q = quat_from_normals(normals, rng)
        else:
            q = random_quaternions(n, rng)

        o = np.broadcast_to(np.asarray(opacities, dtype=np.float64), (n,))
        if not ((o > 0) & (o < 1)).all():
            raise ValueError("SurfelSet.create(): opacities must lie strictly inside (0, 1)")

        def attr(value: Any, name: str, width: int) -> np.ndarray:
            value = DEFAULTS[name] if value is None else value
            arr = np.asarray(value, dtype=np.float32)
            shape = (n, width) if width > 1 else (n,)
            if arr.ndim == 1 and width > 1 and arr.shape[0] == width and n != width:
                arr = arr[None, :]
            return np.broadcast_to(arr, shape).copy()

        k, ki = sh_coeff_count(sh_degree), sh_coeff_count(ind_degree)
        sh = np.zeros((n, k, 3), np.float32)
        sh[:, 0, :] = rgb_to_sh_dc(np.full((n, 3), 0.5) if colors is None else colors)
        return cls(
            centers=centers, quaternions=q, log_scales=np.log(s),
            opacity_logits=logit_of(o), sh=sh,
            albedo=attr(albedo, "albedo", 3), metallic=attr(metallic, "metallic", 1),
            roughness=attr(roughness, "roughness", 1), clay=attr(clay, "clay", 3),
            ind_sh=_black_sh(n, ki),
        )

    @classmethod
    def from_points(cls, points: np.ndarray, *, normals: np.ndarray | None = None,
                    colors: np.ndarray | None = None, scale_factor: float = 1.0,
                    **kwargs: Any) -> "SurfelSet":
        """Surfels at the points of a point cloud (e.g. COLMAP's ``points3D``).

        The scale of each surfel is the mean distance to its three nearest
        neighbours (as 3DGS initialises), times ``scale_factor``.

        Args:
            points: [N, 3].
            normals: optional [N, 3]; orientations are random without them.
            colors: optional [N, 3] in [0, 1] (uint8 in [0, 255] is accepted).
            kwargs: forwarded to :meth:`create`.
        """
        from scipy.spatial import cKDTree

        points = np.asarray(points, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) < 2:
            raise ValueError(f"SurfelSet.from_points(): need an [N >= 2, 3] array, got {list(points.shape)}")
        k = min(4, len(points))
        dist, _ = cKDTree(points).query(points, k=k)
        scale = np.maximum(dist[:, 1:].mean(axis=1), 1e-7) * scale_factor
        if colors is not None:
            colors = np.asarray(colors)
            colors = colors / 255.0 if colors.dtype == np.uint8 or colors.max() > 1.0 else colors
        return cls.create(points, scales=scale, normals=normals, colors=colors, **kwargs)

    @classmethod
    def in_sphere(cls, count: int, *, radius: float = 1.0, center=(0.0, 0.0, 0.0),
                  seed: int = 0, **kwargs: Any) -> "SurfelSet":
        """``count`` surfels uniformly distributed inside a ball, random orientations.

        The scale is chosen so the discs would tile a sphere of that radius
        about once: s = r * sqrt(4 / count).
        """
        if count < 1 or radius <= 0:
            raise ValueError(f"SurfelSet.in_sphere(): need count >= 1 and radius > 0, got {count}, {radius}")
        rng = np.random.default_rng(seed)
        d = rng.normal(size=(count, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        r = radius * rng.uniform(size=(count, 1)) ** (1.0 / 3.0)
        pts = np.asarray(center, np.float64) + d * r
        kwargs.setdefault("opacities", 0.1)
        return cls.create(pts, scales=radius * math.sqrt(4.0 / count), seed=seed, **kwargs)

    @classmethod
    def on_mesh(cls, mesh: Any, count: int, *, seed: int = 0, scale_factor: float = 2.0,
                smooth_normals: bool = True, inset: float = 0.0,
                offset: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
                **kwargs: Any) -> "SurfelSet":
        """``count`` surfels on the surface of a mesh, tangent to it.

        Args:
            mesh: a ``trimesh.Trimesh`` or a path trimesh can read.
            count: number of surfels (area-uniform sampling).
            scale_factor: multiplies the scale sqrt(area / (pi count)) at which
                the 1-sigma discs cover the surface about once (default 2: random
                positions leave see-through holes at 1.5, measured ~2.5% of pixels).
            smooth_normals: orient surfels by the interpolated vertex normals
                (default) rather than the face normals, so that surfels on a
                flat face are not exactly coplanar.
            inset: spread half of the surfels through a shell this thick under the
                surface (in the mesh's units; each moved in along its normal by a uniform
                random distance in [0, inset)); the other half stay on it. Where the mesh
                bounds the object from outside, as a visual hull does, surfels then also
                start at the depth of the concavities it spans. 0 (default): all on it.
            offset: called with the sampled points [N, 3] and their normals [N, 3], returns
                how far to move each in along its normal (e.g. the clay's depths of
                :func:`mi_claygs.train.carve.clay_carve_depths`), before the ``inset``.
            kwargs: forwarded to :meth:`create` (e.g. ``opacities``, ``clay``).
        """
        import trimesh

        if isinstance(mesh, (str, os.PathLike)):
            path = Path(mesh)
            if not path.is_file():
                raise FileNotFoundError(f"SurfelSet.on_mesh(): mesh file {str(path)!r} does not exist")
            mesh = trimesh.load(path, force="mesh")
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise ValueError("SurfelSet.on_mesh(): need a triangle mesh with at least one face")
        if count < 1:
            raise ValueError(f"SurfelSet.on_mesh(): count must be >= 1, got {count}")
        if not inset >= 0:
            raise ValueError(f"SurfelSet.on_mesh(): inset must be >= 0, got {inset}")
        pts, face = trimesh.sample.sample_surface(mesh, count, seed=seed)
        if smooth_normals:
            # Interpolated vertex normals: surfels on one flat face must not be
            # exactly coplanar (the traversal merges hits at equal distance).
            bary = trimesh.triangles.points_to_barycentric(mesh.triangles[face], pts)
            normals = np.einsum("nk,nkc->nc", bary, mesh.vertex_normals[mesh.faces[face]])
        else:
            normals = mesh.face_normals[face]
        if offset is not None:
            depth = np.asarray(offset(pts, normals), np.float64).reshape(-1)
            if depth.shape != (len(pts),) or not np.isfinite(depth).all():
                raise ValueError(f"SurfelSet.on_mesh(): offset must give {len(pts)} finite depths, "
                                 f"got shape {depth.shape}")
            pts = pts - _unit_rows(normals) * depth[:, None]
        if inset > 0:
            rng = np.random.default_rng(seed)
            depth = rng.uniform(0.0, inset, len(pts)) * (rng.random(len(pts)) < 0.5)
            pts = pts - _unit_rows(normals) * depth[:, None]
        scale = math.sqrt(mesh.area / (math.pi * count)) * scale_factor
        kwargs.setdefault("opacities", 0.9)
        return cls.create(pts, scales=scale, normals=normals, seed=seed, **kwargs)

    # ------------------------------------------------------------------- PLY

    def save_ply(self, path: str | os.PathLike, *, flat_scale: bool = False) -> Path:
        """Writes the surfels as a 2DGS-compatible binary PLY (see the module doc).

        The file is written to a temporary name and renamed, so a crash never
        leaves a truncated model behind.
        """
        from plyfile import PlyData, PlyElement

        path = Path(path)
        cols = ply_columns(self, flat_scale=flat_scale)
        dtype = [(name, "f4") for name in cols]
        data = np.empty(len(self), dtype=dtype)
        for name, values in cols.items():
            data[name] = values
        tmp = path.with_name(path.name + ".tmp")
        PlyData([PlyElement.describe(data, "vertex")], text=False, byte_order="<").write(str(tmp))
        os.replace(tmp, path)
        return path

    @classmethod
    def load_ply(cls, path: str | os.PathLike) -> "SurfelSet":
        """Reads a surfel PLY: ours or a plain 2DGS model.

        Raises:
            SurfelFileError: missing file, not a PLY, no ``vertex`` element,
                missing 2DGS attributes (named), NaN values or bad ranges.
        """
        from plyfile import PlyData

        path = Path(path)
        if not path.is_file():
            raise SurfelFileError(f"surfel file {str(path)!r} does not exist")
        try:
            ply = PlyData.read(str(path))
        except Exception as e:  # plyfile raises several types
            raise SurfelFileError(f"surfel file {str(path)!r} is not a readable PLY file: {e}") from None
        if "vertex" not in ply:
            raise SurfelFileError(f"surfel file {str(path)!r} has no 'vertex' element")
        v = ply["vertex"].data
        names = set(v.dtype.names or ())
        missing = [a for a in _REQUIRED_2DGS if a not in names]
        if missing:
            raise SurfelFileError(
                f"surfel file {str(path)!r} lacks the 2DGS attributes {missing}; a surfel PLY needs "
                f"{' '.join(_REQUIRED_2DGS)} (write it with SurfelSet.save_ply or the 2DGS trainer)")
        n = len(v)

        def col(name: str) -> np.ndarray:
            return np.asarray(v[name], dtype=np.float32)

        def stack(prefix: str, count: int) -> np.ndarray:
            return np.stack([col(f"{prefix}{i}") for i in range(count)], axis=1) if count else np.zeros((n, 0), np.float32)

        def count_of(prefix: str) -> int:
            k = 0
            while f"{prefix}{k}" in names:
                k += 1
            return k

        n_rest = count_of("f_rest_")
        if n_rest % 3:
            raise SurfelFileError(f"surfel file {str(path)!r}: {n_rest} f_rest_* attributes is not a multiple of 3")
        k = 1 + n_rest // 3
        try:
            sh_degree_of(k, "f_rest")
        except ValueError as e:
            raise SurfelFileError(f"surfel file {str(path)!r}: {e}") from None
        sh = np.zeros((n, k, 3), np.float32)
        sh[:, 0, :] = stack("f_dc_", 3)
        if n_rest:
            sh[:, 1:, :] = stack("f_rest_", n_rest).reshape(n, 3, k - 1).transpose(0, 2, 1)

        def extra(name: str, width: int) -> np.ndarray:
            keys = [f"{name}_{i}" for i in range(width)] if width > 1 else [name]
            present = [key in names for key in keys]
            if all(present):
                arr = np.stack([col(key) for key in keys], axis=1)
                return arr if width > 1 else arr[:, 0]
            if any(present):
                raise SurfelFileError(f"surfel file {str(path)!r} has only some of {keys}")
            return np.full((n, width) if width > 1 else (n,), DEFAULTS[name], np.float32)

        n_ind = count_of("ind_")
        if n_ind % 3:
            raise SurfelFileError(f"surfel file {str(path)!r}: {n_ind} ind_* attributes is not a multiple of 3")
        if n_ind:
            ki = n_ind // 3
            try:
                sh_degree_of(ki, "ind")
            except ValueError as e:
                raise SurfelFileError(f"surfel file {str(path)!r}: {e}") from None
            ind = stack("ind_", n_ind).reshape(n, 3, ki).transpose(0, 2, 1)
        else:
            ind = _black_sh(n, 1)
        try:
            return cls(
                centers=np.stack([col("x"), col("y"), col("z")], axis=1),
                quaternions=stack("rot_", 4), log_scales=stack("scale_", 2),
                opacity_logits=col("opacity"), sh=sh,
                albedo=extra("albedo", 3), metallic=extra("metallic", 1),
                roughness=extra("roughness", 1), clay=extra("clay", 3), ind_sh=ind,
            )
        except ValueError as e:
            raise SurfelFileError(f"surfel file {str(path)!r}: {e}") from None


def ply_columns(s: SurfelSet, *, flat_scale: bool = False) -> dict[str, np.ndarray]:
    """The PLY columns of a surfel set, in file order (see the module doc)."""
    n, k = len(s), s.sh.shape[1]
    cols: dict[str, np.ndarray] = {}
    for i, a in enumerate("xyz"):
        cols[a] = s.centers[:, i]
    nrm = s.normals if n else np.zeros((0, 3), np.float32)
    for i, a in enumerate(("nx", "ny", "nz")):
        cols[a] = nrm[:, i]
    for i in range(3):
        cols[f"f_dc_{i}"] = s.sh[:, 0, i]
    rest = s.sh[:, 1:, :].transpose(0, 2, 1).reshape(n, 3 * (k - 1))
    for i in range(rest.shape[1]):
        cols[f"f_rest_{i}"] = rest[:, i]
    cols["opacity"] = s.opacity_logits
    cols["scale_0"], cols["scale_1"] = s.log_scales[:, 0], s.log_scales[:, 1]
    if flat_scale:
        cols["scale_2"] = np.full(n, math.log(1e-6), np.float32)
    for i in range(4):
        cols[f"rot_{i}"] = s.quaternions[:, i]
    for i in range(3):
        cols[f"albedo_{i}"] = s.albedo[:, i]
    cols["metallic"], cols["roughness"] = s.metallic, s.roughness
    for i in range(3):
        cols[f"clay_{i}"] = s.clay[:, i]
    ki = s.ind_sh.shape[1]
    ind = s.ind_sh.transpose(0, 2, 1).reshape(n, 3 * ki)
    for i in range(ind.shape[1]):
        cols[f"ind_{i}"] = ind[:, i]
    return cols
