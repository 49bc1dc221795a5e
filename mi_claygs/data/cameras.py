"""Pinhole cameras and the one converter between camera conventions.

Every dataset loader turns its native camera description into a :class:`Camera`
here, and every renderer gets its Mitsuba sensor from here. No other module flips
camera axes.

Camera-space axes of the conventions we meet::

    convention            x        y        looks along   used by
    OpenCV / COLMAP       right    down     +z            COLMAP, DTU (IDR/NeuS), NeRO, our `Camera`
    OpenGL / Blender      right    up       -z            NeRF-synthetic, Shiny Blender JSON
    Mitsuba `perspective` left     up       +z            ``sensor.to_world``

so, as camera-to-world matrices (``diag`` acts on the camera axes, on the right)::

    c2w_opencv  = c2w_opengl  @ diag(1, -1, -1, 1)
    to_world_mi = c2w_opengl  @ diag(-1, 1, -1, 1)    (DESIGN.md: Blender matrix_world @ ...)
    to_world_mi = c2w_opencv  @ diag(-1, -1, 1, 1)

Pixel coordinates are continuous with the **centre of pixel (i, j) at
(i + 0.5, j + 0.5)** (COLMAP's convention; also Mitsuba's film and NeRF's
``cx = W / 2``). Loaders of data whose intrinsics put pixel centres at integers
(OpenCV calibration, DTU/IDR) shift ``cx, cy`` by +0.5 on the way in.

Depth: Mitsuba's ``depth`` AOV is the **ray distance** from the camera centre;
Blender's Z pass (and NeRO's depth PNGs) is **planar depth** along the optical
axis. :func:`ray_distance_to_planar_depth` and :func:`planar_depth_to_ray_distance`
convert between them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

#: Right-multiplied axis flips between camera conventions (see module docstring).
OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])
OPENCV_TO_MITSUBA = np.diag([-1.0, -1.0, 1.0, 1.0])
OPENGL_TO_MITSUBA = np.diag([-1.0, 1.0, -1.0, 1.0])

#: Largest relative difference |fx/fy - 1| a Mitsuba sensor may absorb by using the
#: mean focal length (Mitsuba's perspective camera has square pixels only). DTU's
#: calibrations differ by ~0.3 %, i.e. about one pixel at the border of a 1600 px image.
DEFAULT_ANISOTROPY_TOL = 0.005

#: Near clipping distance of the sensors the optimiser renders with: rendered depths start there.
NEAR_CLIP = 1e-2


class CameraError(ValueError):
    """Invalid camera parameters (non-rigid pose, bad intrinsics, unsupported model)."""


def _as_matrix(m: Any, shape: tuple[int, int], what: str) -> np.ndarray:
    try:
        a = np.asarray(m, dtype=np.float64)
    except (TypeError, ValueError):
        raise CameraError(f"{what}: expected a {shape[0]}x{shape[1]} matrix of numbers, got "
                          f"{str(m)[:60]!r}") from None
    if a.shape == (3, 4) and shape == (4, 4):
        a = np.vstack([a, [0.0, 0.0, 0.0, 1.0]])
    if a.shape != shape:
        raise CameraError(f"{what}: expected a {shape[0]}x{shape[1]} matrix, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise CameraError(f"{what}: matrix has non-finite entries:\n{a}")
    return a


def _check_rigid(m: np.ndarray, what: str, tol: float = 1e-4) -> None:
    r = m[:3, :3]
    if (np.abs(r.T @ r - np.eye(3)).max() > tol or abs(np.linalg.det(r) - 1.0) > tol
            or np.abs(m[3] - [0, 0, 0, 1]).max() > tol):
        raise CameraError(f"{what}: the pose is not a rotation + translation (rotation part "
                          f"has scale or shear, or last row is not [0,0,0,1]):\n{m}\n"
                          f"Normalise the scene with a similarity transform applied to "
                          f"positions, not inside the camera matrix.")


def intrinsics_from_fov(fov_deg: float, width: int, height: int, *,
                        axis: str = "x") -> np.ndarray:
    """Pinhole ``K`` (square pixels, centred principal point) from a field of view.

    Args:
        fov_deg: full field of view in degrees along ``axis``.
        width: image width in pixels.
        height: image height in pixels.
        axis: ``'x'`` (horizontal; NeRF's ``camera_angle_x``), ``'y'``, ``'larger'``
            or ``'smaller'`` image axis (Blender's ``camera.data.angle`` with sensor
            fit AUTO refers to the larger axis).

    Returns:
        ``K`` ``[3, 3]``.
    """
    if not 0.0 < fov_deg < 180.0:
        raise CameraError(f"intrinsics_from_fov(): fov={fov_deg} degrees must be in (0, 180)")
    extent = {"x": width, "y": height, "larger": max(width, height),
              "smaller": min(width, height)}.get(axis)
    if extent is None:
        raise CameraError(f"intrinsics_from_fov(): axis={axis!r}; use 'x', 'y', 'larger' or "
                          f"'smaller'")
    f = 0.5 * extent / math.tan(0.5 * math.radians(fov_deg))
    return np.array([[f, 0.0, 0.5 * width], [0.0, f, 0.5 * height], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------
#  Rotations (COLMAP quaternions are [w, x, y, z], world-to-camera)
# --------------------------------------------------------------------------

def qvec_to_rotmat(qvec: np.ndarray) -> np.ndarray:
    """Unit quaternion ``[w, x, y, z]`` → rotation matrix ``[3, 3]`` (normalises first)."""
    q = np.asarray(qvec, dtype=np.float64)
    n = np.linalg.norm(q)
    if q.shape != (4,) or n < 1e-12:
        raise CameraError(f"qvec_to_rotmat(): {qvec!r} is not a non-zero 4-vector [w, x, y, z]")
    w, x, y, z = q / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])


def rotmat_to_qvec(r: np.ndarray) -> np.ndarray:
    """Rotation matrix ``[3, 3]`` → unit quaternion ``[w, x, y, z]`` with ``w >= 0``."""
    r = np.asarray(r, dtype=np.float64)
    # Symmetric 4x4 whose top eigenvector is the quaternion (numerically robust).
    k = np.array([
        [r[0, 0] - r[1, 1] - r[2, 2], 0, 0, 0],
        [r[1, 0] + r[0, 1], r[1, 1] - r[0, 0] - r[2, 2], 0, 0],
        [r[2, 0] + r[0, 2], r[2, 1] + r[1, 2], r[2, 2] - r[0, 0] - r[1, 1], 0],
        [r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1], r[0, 0] + r[1, 1] + r[2, 2]],
    ]) / 3.0
    vals, vecs = np.linalg.eigh(k)
    x, y, z, w = vecs[:, np.argmax(vals)]
    q = np.array([w, x, y, z])
    return -q if q[0] < 0 else q


# --------------------------------------------------------------------------
#  Camera
# --------------------------------------------------------------------------

@dataclass(frozen=True)
class Camera:
    """A pinhole camera: image size, intrinsics and an OpenCV camera-to-world pose.

    Attributes:
        width: image width in pixels.
        height: image height in pixels.
        K: intrinsics ``[3, 3]`` (pixel centres at +0.5, see module docstring).
        c2w: OpenCV camera-to-world ``[4, 4]`` (x right, y down, looks along +z).
    """

    width: int
    height: int
    K: np.ndarray = field(repr=False)
    c2w: np.ndarray = field(repr=False)

    def __post_init__(self) -> None:
        if int(self.width) != self.width or int(self.height) != self.height \
                or self.width < 1 or self.height < 1:
            raise CameraError(f"Camera: image size {self.width}x{self.height} must be "
                              f"positive integers")
        K = _as_matrix(self.K, (3, 3), "Camera.K")
        c2w = _as_matrix(self.c2w, (4, 4), "Camera.c2w")
        if K[0, 0] <= 0 or K[1, 1] <= 0 or abs(K[0, 1]) > 1e-6 * K[0, 0] \
                or np.abs(K[2] - [0, 0, 1]).max() > 1e-9:
            raise CameraError(f"Camera.K must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] with "
                              f"fx, fy > 0 and no skew; got\n{K}")
        _check_rigid(c2w, "Camera.c2w")
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "c2w", c2w)

    # ---- constructors ---------------------------------------------------------------
    @classmethod
    def from_opengl(cls, c2w_opengl: np.ndarray, width: int, height: int, *,
                    fov_deg: float | None = None, fov_axis: str = "x",
                    K: np.ndarray | None = None) -> Camera:
        """From a Blender/OpenGL camera-to-world (NeRF ``transform_matrix``).

        Args:
            c2w_opengl: ``[4, 4]`` (or ``[3, 4]``) camera-to-world, camera looks along -z.
            width: image width.
            height: image height.
            fov_deg: field of view in degrees along ``fov_axis`` (give this or ``K``).
            fov_axis: see :func:`intrinsics_from_fov`.
            K: intrinsics ``[3, 3]`` instead of a field of view.
        """
        if (fov_deg is None) == (K is None):
            raise CameraError("Camera.from_opengl(): give exactly one of fov_deg and K")
        if K is None:
            K = intrinsics_from_fov(fov_deg, width, height, axis=fov_axis)
        c2w = _as_matrix(c2w_opengl, (4, 4), "Camera.from_opengl()") @ OPENGL_TO_OPENCV
        return cls(width, height, K, c2w)

    @classmethod
    def from_w2c(cls, w2c: np.ndarray, K: np.ndarray, width: int, height: int) -> Camera:
        """From an OpenCV world-to-camera ``[R | t]`` (``[3, 4]`` or ``[4, 4]``)."""
        w2c = _as_matrix(w2c, (4, 4), "Camera.from_w2c()")
        _check_rigid(w2c, "Camera.from_w2c()")
        return cls(width, height, K, _rigid_inverse(w2c))

    @classmethod
    def from_colmap(cls, qvec: np.ndarray, tvec: np.ndarray, K: np.ndarray, width: int,
                    height: int) -> Camera:
        """From a COLMAP image pose (world-to-camera quaternion ``[w,x,y,z]`` and ``t``)."""
        w2c = np.eye(4)
        w2c[:3, :3] = qvec_to_rotmat(qvec)
        w2c[:3, 3] = np.asarray(tvec, dtype=np.float64)
        return cls.from_w2c(w2c, K, width, height)

    @classmethod
    def from_mitsuba(cls, to_world: np.ndarray, fov_deg: float, width: int, height: int, *,
                     fov_axis: str = "x") -> Camera:
        """From a Mitsuba ``perspective`` sensor's ``to_world`` and ``fov``."""
        c2w = _as_matrix(to_world, (4, 4), "Camera.from_mitsuba()") @ OPENCV_TO_MITSUBA
        return cls(width, height, intrinsics_from_fov(fov_deg, width, height, axis=fov_axis), c2w)

    @classmethod
    def look_at(cls, origin: np.ndarray, target: np.ndarray, up: np.ndarray, *, fov_deg: float,
                width: int, height: int, fov_axis: str = "x") -> Camera:
        """A camera at ``origin`` looking at ``target`` with image-up close to ``up``."""
        o = np.asarray(origin, dtype=np.float64)
        fwd = np.asarray(target, dtype=np.float64) - o
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, np.asarray(up, dtype=np.float64))
        if np.linalg.norm(right) < 1e-9:
            raise CameraError(f"Camera.look_at(): up={up!r} is parallel to the view direction")
        right /= np.linalg.norm(right)
        down = np.cross(fwd, right)
        c2w = np.eye(4)
        c2w[:3, 0], c2w[:3, 1], c2w[:3, 2], c2w[:3, 3] = right, down, fwd, o
        return cls(width, height, intrinsics_from_fov(fov_deg, width, height, axis=fov_axis), c2w)

    # ---- derived quantities ------------------------------------------------------------
    @property
    def w2c(self) -> np.ndarray:
        """OpenCV world-to-camera ``[4, 4]``."""
        return _rigid_inverse(self.c2w)

    @property
    def c2w_opengl(self) -> np.ndarray:
        """Blender/OpenGL camera-to-world ``[4, 4]`` (NeRF ``transform_matrix``)."""
        return self.c2w @ OPENGL_TO_OPENCV

    @property
    def to_world_mitsuba(self) -> np.ndarray:
        """Mitsuba ``perspective`` ``to_world`` ``[4, 4]``."""
        return self.c2w @ OPENCV_TO_MITSUBA

    @property
    def center(self) -> np.ndarray:
        """Camera centre in world space ``[3]``."""
        return self.c2w[:3, 3].copy()

    @property
    def qvec_tvec(self) -> tuple[np.ndarray, np.ndarray]:
        """COLMAP world-to-camera quaternion ``[w, x, y, z]`` and translation ``[3]``."""
        w2c = self.w2c
        return rotmat_to_qvec(w2c[:3, :3]), w2c[:3, 3].copy()

    @property
    def fov_x_deg(self) -> float:
        """Horizontal field of view in degrees (NeRF ``camera_angle_x`` in degrees)."""
        return math.degrees(2.0 * math.atan(0.5 * self.width / self.K[0, 0]))

    @property
    def fov_y_deg(self) -> float:
        """Vertical field of view in degrees."""
        return math.degrees(2.0 * math.atan(0.5 * self.height / self.K[1, 1]))

    def resized(self, width: int, height: int) -> Camera:
        """The same camera for images resampled to ``width`` x ``height``."""
        sx, sy = width / self.width, height / self.height
        K = self.K.copy()
        K[0] *= sx
        K[1] *= sy
        return replace(self, width=int(width), height=int(height), K=K)

    # ---- projection --------------------------------------------------------------------
    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Projects world points to continuous pixel coordinates.

        Args:
            points: ``[N, 3]`` world-space points.

        Returns:
            ``(uv, z)``: ``uv`` ``[N, 2]`` pixel coordinates (pixel ``(i, j)`` spans
            ``[i, i+1) x [j, j+1)``), ``z`` ``[N]`` planar depth (negative: behind).
        """
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        pc = p @ self.w2c[:3, :3].T + self.w2c[:3, 3]
        z = pc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (pc[:, :2] / z[:, None]) * self.K[[0, 1], [0, 1]] + self.K[[0, 1], [2, 2]]
        return uv, z

    def ray_directions(self, uv: np.ndarray) -> np.ndarray:
        """Unit world-space directions of rays through pixel coordinates ``uv`` ``[N, 2]``."""
        uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
        d = np.stack([(uv[:, 0] - self.K[0, 2]) / self.K[0, 0],
                      (uv[:, 1] - self.K[1, 2]) / self.K[1, 1], np.ones(len(uv))], axis=1)
        d = d @ self.c2w[:3, :3].T
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def distance_from_center(self, depth: np.ndarray, near_clip: float,
                             hit: np.ndarray | None = None) -> np.ndarray:
        """``[H, W]`` ray distances from the camera centre, from a Mitsuba depth map.

        A perspective sensor starts its rays on the near plane, so Mitsuba's depth
        misses ``near_clip * |ray|``; this adds it back where ``hit`` (default
        ``depth > 0``) and leaves 0 elsewhere.
        """
        depth = np.asarray(depth)
        hit = depth > 0 if hit is None else np.asarray(hit, bool).reshape(depth.shape)
        return np.where(hit, depth + near_clip * self.pixel_ray_norms(), 0.0)

    def pixel_ray_norms(self) -> np.ndarray:
        """``[H, W]`` length of the camera-space ray ``((u-cx)/fx, (v-cy)/fy, 1)`` at pixel centres.

        Ray distance = planar depth * this.
        """
        u = np.arange(self.width) + 0.5
        v = np.arange(self.height) + 0.5
        x = (u[None, :] - self.K[0, 2]) / self.K[0, 0]
        y = (v[:, None] - self.K[1, 2]) / self.K[1, 1]
        return np.sqrt(1.0 + x * x + y * y)

    # ---- Mitsuba -------------------------------------------------------------------------
    def mitsuba_intrinsics(self, *, anisotropy_tol: float = DEFAULT_ANISOTROPY_TOL
                           ) -> dict[str, float]:
        """``fov`` (degrees, ``fov_axis='x'``) and principal point offsets for Mitsuba.

        Mitsuba's ``principal_point_offset_x/y`` are fractions of the film width /
        height by which the optical axis moves *left / up* of the film centre.

        Raises:
            CameraError: ``fx`` and ``fy`` differ by more than ``anisotropy_tol``
                (Mitsuba's perspective sensor has square pixels only).
        """
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        if abs(fx / fy - 1.0) > anisotropy_tol:
            raise CameraError(
                f"Camera: fx={fx:.3f} and fy={fy:.3f} differ by {abs(fx / fy - 1):.2%}, more "
                f"than Mitsuba's square-pixel sensor can absorb (tolerance "
                f"{anisotropy_tol:.2%}); resample the images to square pixels (scale the "
                f"height by fx/fy) or raise anisotropy_tol.")
        f = 0.5 * (fx + fy)
        return {"fov": math.degrees(2.0 * math.atan(0.5 * self.width / f)),
                "principal_point_offset_x": (0.5 * self.width - cx) / self.width,
                "principal_point_offset_y": (0.5 * self.height - cy) / self.height}

    def sensor_dict(self, *, near_clip: float = 1e-2, far_clip: float = 1e4,
                    pixel_format: str = "rgba", sampler: dict | None = None,
                    anisotropy_tol: float = DEFAULT_ANISOTROPY_TOL) -> dict:
        """A ``mi.load_dict`` description of this camera (needs a Mitsuba variant set).

        Args:
            near_clip: near clipping distance.
            far_clip: far clipping distance.
            pixel_format: ``hdrfilm`` pixel format (``'rgba'`` gives coverage alpha).
            sampler: optional sampler dict (e.g. ``{'type': 'independent', 'sample_count': 16}``).
            anisotropy_tol: see :meth:`mitsuba_intrinsics`.

        Returns:
            A ``perspective`` sensor dict with an ``hdrfilm`` (box filter, no clamping).
        """
        import mitsuba as mi

        d = {"type": "perspective", "fov_axis": "x",
             "near_clip": float(near_clip), "far_clip": float(far_clip),
             "to_world": mi.ScalarTransform4f(self.to_world_mitsuba.tolist()),
             "film": {"type": "hdrfilm", "width": self.width, "height": self.height,
                      "pixel_format": pixel_format, "rfilter": {"type": "box"},
                      "sample_border": False}}
        d.update(self.mitsuba_intrinsics(anisotropy_tol=anisotropy_tol))
        if sampler is not None:
            d["sampler"] = sampler
        return d

    def sensor(self, **kwargs: Any):
        """``mi.load_dict(self.sensor_dict(**kwargs))``."""
        import mitsuba as mi

        return mi.load_dict(self.sensor_dict(**kwargs))


def _rigid_inverse(m: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    r = m[:3, :3]
    out[:3, :3] = r.T
    out[:3, 3] = -r.T @ m[:3, 3]
    return out


# --------------------------------------------------------------------------
#  Depth conventions
# --------------------------------------------------------------------------

def ray_distance_to_planar_depth(distance: np.ndarray, camera: Camera) -> np.ndarray:
    """Mitsuba ``depth`` AOV (ray distance) ``[H, W]`` → planar camera z ``[H, W]``."""
    return np.asarray(distance) / camera.pixel_ray_norms()


def planar_depth_to_ray_distance(depth: np.ndarray, camera: Camera) -> np.ndarray:
    """Planar camera z (Blender Z pass, NeRO depth) ``[H, W]`` → ray distance ``[H, W]``."""
    return np.asarray(depth) * camera.pixel_ray_norms()
