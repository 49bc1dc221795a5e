"""Real spherical harmonics in the 3DGS/2DGS convention (degrees 0..3).

The basis constants and signs are those of the official 3DGS ``eval_sh``, so
radiance SH read from a 2DGS/3DGS model evaluate to the colours its authors
trained. Colours are ``0.5 + sum_k Y_k(d) c_k`` (the caller adds the 0.5 and
clamps), ``d`` the unit direction from the camera towards the surfel.

:func:`sh_basis` works on Dr.Jit arrays and NumPy arrays alike (it only uses
arithmetic), which is how the NumPy reference in the tests stays a twin.
"""

from __future__ import annotations

from typing import Any, Sequence

C0 = 0.28209479177387814
C1 = 0.4886025119029199
C2 = (1.0925484305920792, -1.0925484305920792, 0.31539156525252005,
      -1.0925484305920792, 0.5462742152960396)
C3 = (-0.5900435899266435, 2.890611442640554, -0.4570457994644658,
      0.3731763325901154, -0.4570457994644658, 1.445305721320277,
      -0.5900435899266435)


def sh_basis(degree: int, x: Any, y: Any, z: Any) -> list[Any]:
    """The (degree+1)^2 basis values Y_k at unit direction (x, y, z)."""
    if degree not in (0, 1, 2, 3):
        raise ValueError(f"sh_basis(): degree {degree!r} is not in 0..3")
    out = [C0 + 0.0 * x]
    if degree >= 1:
        out += [-C1 * y, C1 * z, -C1 * x]
    if degree >= 2:
        xx, yy, zz, xy, yz, xz = x * x, y * y, z * z, x * y, y * z, x * z
        out += [C2[0] * xy, C2[1] * yz, C2[2] * (2.0 * zz - xx - yy),
                C2[3] * xz, C2[4] * (xx - yy)]
    if degree >= 3:
        out += [C3[0] * y * (3.0 * xx - yy), C3[1] * xy * z,
                C3[2] * y * (4.0 * zz - xx - yy),
                C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy),
                C3[4] * x * (4.0 * zz - xx - yy), C3[5] * z * (xx - yy),
                C3[6] * x * (xx - 3.0 * yy)]
    return out


def sh_eval_rgb(coeffs: Sequence[Any], degree: int, x: Any, y: Any, z: Any) -> list[Any]:
    """sum_k Y_k(d) c_k for RGB coefficients.

    Args:
        coeffs: flat sequence of 3 (degree+1)^2 values, coefficient-major
            (c_0.r, c_0.g, c_0.b, c_1.r, ...).
    """
    return sh_combine_rgb(coeffs, sh_basis(degree, x, y, z))


def sh_combine_rgb(coeffs: Sequence[Any], basis: Sequence[Any]) -> list[Any]:
    """sum_k b_k c_k for RGB coefficients (laid out as in :func:`sh_eval_rgb`) and basis
    values ``basis`` (the Y_k at one direction, or any linear combination of them)."""
    if len(coeffs) != 3 * len(basis):
        raise ValueError(f"sh_eval_rgb(): expected {3 * len(basis)} coefficients, got {len(coeffs)}")
    rgb = [0.0, 0.0, 0.0]
    for k, b in enumerate(basis):
        for c in range(3):
            rgb[c] = rgb[c] + b * coeffs[3 * k + c]
    return rgb
