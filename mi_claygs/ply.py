"""Surfel PLY files: the 2DGS layout with our extras.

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

A **3DGS model** (a ``scale_2`` that is not flat) is converted by one rule: each
Gaussian becomes the surfel of its two longest axes, its shortest axis the
normal (the rotation's columns permuted cyclically, so the frame stays
right-handed); a warning gives the thickness given up (the median ratio of the
shortest to the longest axis).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from .parameters import DEFAULTS, PARAMS, black_sh, sh_degree_of

#: The 2DGS attributes every surfel PLY has.
REQUIRED_2DGS = ("x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity",
                 "scale_0", "scale_1", "rot_0", "rot_1", "rot_2", "rot_3")

#: Our extra attributes, in file order (after the 2DGS ones, before ``ind_*``); a plain 2DGS file
#: lacks them and reads as their defaults.
EXTRAS = tuple(PARAMS[name] for name in ("albedo", "metallic", "roughness", "clay"))


class SurfelFileError(ValueError):
    """A surfel PLY file is missing, unreadable or malformed."""


def _keys(name: str, width: int) -> list[str]:
    return [f"{name}_{i}" for i in range(width)] if width > 1 else [name]


def ply_columns(s: Any, *, flat_scale: bool = False) -> dict[str, np.ndarray]:
    """The PLY columns of a :class:`~mi_claygs.surfels.SurfelSet`, in file order (see the module doc)."""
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
    for p in EXTRAS:
        arr = getattr(s, p.name).reshape(n, -1)
        for i, key in enumerate(_keys(p.name, p.width)):
            cols[key] = arr[:, i]
    ki = s.ind_sh.shape[1]
    ind = s.ind_sh.transpose(0, 2, 1).reshape(n, 3 * ki)
    for i in range(ind.shape[1]):
        cols[f"ind_{i}"] = ind[:, i]
    return cols


def write_surfel_ply(s: Any, path: str | os.PathLike, *, flat_scale: bool = False) -> Path:
    """Writes a surfel set as a binary little-endian PLY, atomically (temporary name, rename)."""
    from plyfile import PlyData, PlyElement

    path = Path(path)
    cols = ply_columns(s, flat_scale=flat_scale)
    data = np.empty(len(s), dtype=[(name, "f4") for name in cols])
    for name, values in cols.items():
        data[name] = values
    tmp = path.with_name(path.name + ".tmp")
    PlyData([PlyElement.describe(data, "vertex")], text=False, byte_order="<").write(str(tmp))
    os.replace(tmp, path)
    return path


def read_surfel_ply(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """The per-surfel arrays of a surfel PLY (ours or a plain 2DGS model), by parameter name.

    Raises:
        SurfelFileError: missing file, not a PLY, no ``vertex`` element, missing 2DGS
            attributes (named), or malformed SH or extras.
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
    missing = [a for a in REQUIRED_2DGS if a not in names]
    if missing:
        raise SurfelFileError(
            f"surfel file {str(path)!r} lacks the 2DGS attributes {missing}; a surfel PLY needs "
            f"{' '.join(REQUIRED_2DGS)} (write it with SurfelSet.save_ply or the 2DGS trainer)")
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

    def sh_count(prefix: str, what: str, extra: int) -> int:
        """Coefficients per channel of the SH stored as ``prefix<i>`` (``extra``: the DC
        coefficients stored apart, as f_dc)."""
        count = count_of(prefix)
        if count % 3:
            raise SurfelFileError(f"surfel file {str(path)!r}: {count} {prefix}* attributes is not a "
                                  f"multiple of 3")
        k = extra + count // 3
        try:
            sh_degree_of(k, what)
        except ValueError as e:
            raise SurfelFileError(f"surfel file {str(path)!r}: {e}") from None
        return k

    if n == 0:
        raise SurfelFileError(f"surfel file {str(path)!r} holds no surfels (its vertex element is "
                              f"empty); give a model with at least one surfel")
    k = sh_count("f_rest_", "f_rest", 1)
    sh = np.zeros((n, k, 3), np.float32)
    sh[:, 0, :] = stack("f_dc_", 3)
    if k > 1:
        sh[:, 1:, :] = stack("f_rest_", 3 * (k - 1)).reshape(n, 3, k - 1).transpose(0, 2, 1)
    quaternions, log_scales = stack("rot_", 4), stack("scale_", 2)
    if "scale_2" in names:
        quaternions, log_scales = flatten_3dgs(quaternions, np.concatenate([log_scales, col("scale_2")[:, None]], 1),
                                               str(path))
    out = {"centers": np.stack([col("x"), col("y"), col("z")], axis=1),
           "quaternions": quaternions, "log_scales": log_scales,
           "opacity_logits": col("opacity"), "sh": sh}
    for p in EXTRAS:
        keys = _keys(p.name, p.width)
        present = [key in names for key in keys]
        if any(present) and not all(present):
            raise SurfelFileError(f"surfel file {str(path)!r} has only some of {keys}")
        if all(present):
            arr = np.stack([col(key) for key in keys], axis=1)
            out[p.name] = arr if p.width > 1 else arr[:, 0]
        else:
            out[p.name] = np.full(p.shape(n), DEFAULTS[p.name], np.float32)
    _warn_suspicious(out, str(path))
    if count_of("ind_"):
        ki = sh_count("ind_", "ind", 0)
        out["ind_sh"] = stack("ind_", 3 * ki).reshape(n, 3, ki).transpose(0, 2, 1)
    else:
        out["ind_sh"] = black_sh(n, 1)
    return out


#: A ``scale_2`` at or below this log-scale is flat (ours write log(1e-6)): not a 3DGS model.
FLAT_LOG_SCALE = math.log(1e-5)


def flatten_3dgs(quaternions: np.ndarray, log_scales: np.ndarray, source: str) -> tuple[np.ndarray, np.ndarray]:
    """The 2DGS surfels of 3DGS Gaussians: (quaternions [N, 4], log-scales [N, 2]) from the
    Gaussians' quaternions [N, 4] and three log-scales [N, 3] (see the module doc for the rule).
    Flat third scales (our ``flat_scale`` files) are dropped without a word."""
    import warnings

    from .rotations import quat_from_matrix, quat_to_matrix

    if not np.any(log_scales[:, 2] > FLAT_LOG_SCALE):
        return quaternions, np.ascontiguousarray(log_scales[:, :2])
    if not np.isfinite(log_scales).all() or not np.isfinite(quaternions).all():
        return quaternions, np.ascontiguousarray(log_scales[:, :2])   # SurfelSet.validate names them
    shortest = np.argmin(log_scales, axis=1)
    # The cyclic column order that puts the shortest axis last: a rotation stays a rotation.
    order = np.stack([(shortest + 1) % 3, (shortest + 2) % 3, shortest], axis=1)
    R = np.take_along_axis(quat_to_matrix(quaternions), np.repeat(order[:, None, :], 3, axis=1), axis=2)
    flat = np.take_along_axis(log_scales, order, axis=1)
    ratio = float(np.median(np.exp(flat[:, 2] - np.maximum(flat[:, 0], flat[:, 1]))))
    warnings.warn(f"surfel file {source!r} is a 3DGS model (scale_2 is not flat): each Gaussian is "
                  f"read as the surfel of its two longest axes, its shortest axis the normal; the "
                  f"median thickness given up is {ratio:.2g} of a Gaussian's length", stacklevel=3)
    return quat_from_matrix(R).astype(np.float32), np.ascontiguousarray(flat[:, :2], dtype=np.float32)


#: Radiance SH coefficients beyond this are suspicious (a DC of 1e3 is a colour of about 280).
SH_WARN = 1e3


def _warn_suspicious(arrays: dict[str, np.ndarray], source: str) -> None:
    """Warnings for legal but suspicious values of a surfel file: radiance SH far out of range,
    surfels much larger or smaller than the model they belong to."""
    import warnings

    sh = arrays["sh"]
    if np.isfinite(sh).all() and np.abs(sh).max() > SH_WARN:
        warnings.warn(f"surfel file {source!r}: radiance SH coefficients up to {np.abs(sh).max():.3g} "
                      f"(2DGS models stay within a few units): the colours will be far out of range",
                      stacklevel=3)
    c, ls = arrays["centers"], arrays["log_scales"]
    if len(c) > 1 and np.isfinite(c).all() and np.all(np.abs(ls) <= 40):   # else: refused by SurfelSet
        extent = float(np.max(c.max(0) - c.min(0)))
        big = float(np.exp(ls.max()))
        if extent > 0 and big > 100 * extent:
            warnings.warn(f"surfel file {source!r}: a surfel {big:.3g} wide in a model {extent:.3g} "
                          f"across; check the scales (2DGS stores log-scales)", stacklevel=3)
