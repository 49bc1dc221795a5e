"""The surfel parameter set: initialisation, validation and PLY I/O.

:class:`SurfelSet` is the variant-independent (NumPy) form of a model of 2D
Gaussian surfels. The Mitsuba shape plugin ``surfels``
(:mod:`mi_claygs.shape`) holds the same quantities as Dr.Jit arrays; this
module is where they are created, validated, read and written.

Its fields are the rows of :data:`mi_claygs.parameters.SURFEL_PARAMS` (names, shapes,
ranges, defaults and activations: the same in memory, in the shape's ``mi.traverse``
parameters, in checkpoints and in the PLY file). Quaternions are (w, x, y, z), normalised on
use; t_u, t_v are the first two columns of their matrix, the normal the third. The clay colour
is also the forward-shaded clay's per-surfel reflectance (the mean of its three channels) with
``clay_albedo="surfels"``.

The PLY layout (2DGS-compatible, with our extras) is described in :mod:`mi_claygs.ply`.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .parameters import (DEFAULTS, PARAMS, SH, SH_C0, UNIT, black_sh, rgb_to_sh_dc, sh_coeff_count,
                         sh_degree_of)
from .ply import SurfelFileError, ply_columns, read_surfel_ply, write_surfel_ply
from .rotations import quat_from_normals, quat_multiply, quat_to_matrix, random_quaternions, unit_rows

def opacity_of(logits: np.ndarray) -> np.ndarray:
    """Opacities in (0, 1) of opacity logits (the logistic sigmoid; float64 inside)."""
    return 1.0 / (1.0 + np.exp(-np.asarray(logits, dtype=np.float64)))


def logit_of(opacity: np.ndarray | float) -> np.ndarray:
    """Opacity logits of opacities in (0, 1): the inverse of :func:`opacity_of`."""
    o = np.asarray(opacity, dtype=np.float64)
    return np.log(o / (1.0 - o))


#: Log-scales beyond +-this are refused: a float32 surfel that small or large breaks the
#: intersection (its squared local coordinates overflow) or the ray-tracing proxy.
LOG_SCALE_LIMIT = 40.0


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
        if n < 0 or self.centers.shape[1] != 3:
            raise ValueError(f"{source}: centers must have shape [N, 3], got {self.centers.shape}")
        for p in PARAMS.values():
            arr = getattr(self, p.name)
            if p.width == SH:
                if arr.ndim != 3 or arr.shape[0] != n or arr.shape[2] != 3:
                    raise ValueError(f"{source}: {p.name} must have shape [N, K, 3], got {list(arr.shape)}")
                sh_degree_of(arr.shape[1], f"{source}: {p.name}")
            elif arr.shape != p.shape(n):
                raise ValueError(f"{source}: {p.name} must have shape {list(p.shape(n))}, got {list(arr.shape)}")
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
        bad = ~(np.abs(self.log_scales) <= LOG_SCALE_LIMIT)
        if bad.any():
            idx = int(np.argwhere(bad)[0][0])
            raise ValueError(f"{source}: log_scales must lie in [-{LOG_SCALE_LIMIT:g}, {LOG_SCALE_LIMIT:g}] "
                             f"(scales e^-{LOG_SCALE_LIMIT:g} to e^{LOG_SCALE_LIMIT:g}), got "
                             f"{float(self.log_scales[idx][np.argmax(np.abs(self.log_scales[idx]))]):g} at surfel "
                             f"{idx}: such a surfel renders nothing or covers everything; fix or drop it")
        for name in UNIT:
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
            ind_sh=black_sh(n, ki),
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
            pts = pts - unit_rows(normals) * depth[:, None]
        if inset > 0:
            rng = np.random.default_rng(seed)
            depth = rng.uniform(0.0, inset, len(pts)) * (rng.random(len(pts)) < 0.5)
            pts = pts - unit_rows(normals) * depth[:, None]
        scale = math.sqrt(mesh.area / (math.pi * count)) * scale_factor
        kwargs.setdefault("opacities", 0.9)
        return cls.create(pts, scales=scale, normals=normals, seed=seed, **kwargs)

    # ------------------------------------------------------------------- PLY

    def save_ply(self, path: str | os.PathLike, *, flat_scale: bool = False) -> Path:
        """Writes the surfels as a 2DGS-compatible binary PLY (:mod:`mi_claygs.ply`), atomically:
        a crash never leaves a truncated model behind."""
        return write_surfel_ply(self, path, flat_scale=flat_scale)

    @classmethod
    def load_ply(cls, path: str | os.PathLike) -> "SurfelSet":
        """Reads a surfel PLY: ours or a plain 2DGS model.

        Raises:
            SurfelFileError: missing file, not a PLY, no ``vertex`` element,
                missing 2DGS attributes (named), NaN values or bad ranges.
        """
        arrays = read_surfel_ply(path)
        try:
            return cls(**arrays)
        except ValueError as e:
            raise SurfelFileError(f"surfel file {str(Path(path))!r}: {e}") from None


__all__ = ["SurfelSet", "SurfelFileError", "SH_C0", "DEFAULTS", "logit_of", "opacity_of",
           "quat_from_normals", "quat_to_matrix", "quat_multiply", "random_quaternions",
           "rgb_to_sh_dc", "sh_coeff_count", "sh_degree_of", "ply_columns"]
