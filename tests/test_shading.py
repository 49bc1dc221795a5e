"""Split-sum shading: GGX terms, the DFG table, and the prefiltered environment.

Every fast path is checked against a slow, obviously correct NumPy twin written
here from the definitions (its own lat-long geometry, its own GGX formula): dense
hemisphere quadrature for the DFG table, and the full sum over every base texel
with its solid angle for the environment.
"""

from __future__ import annotations

import drjit as dr
import mitsuba as mi
import numpy as np
import pytest

# ---------------------------------------------------------------------------
# Slow twins (NumPy, float64)
# ---------------------------------------------------------------------------


def ggx(cos_h, r):
    a2 = r ** 4
    return a2 / (np.pi * (cos_h * cos_h * (a2 - 1.0) + 1.0) ** 2)


def brute_dfg(n_dot_v: float, r: float, n_psi_panels: int = 60, n_chi: int = 2048):
    """(A, B) by dense quadrature over the hemisphere of l (no importance sampling).

    l is parametrised by spherical coordinates (ψ, χ) about the mirror direction,
    Gauss–Legendre panels graded geometrically in ψ (the lobe can be very narrow),
    uniform in χ; the integrand D G (1 − F_c or F_c) / (4 n·v) vanishes below the horizon.
    """
    k = r * r / 2.0
    v = np.array([np.sqrt(1.0 - n_dot_v ** 2), 0.0, n_dot_v])
    mirror = np.array([-v[0], 0.0, n_dot_v])
    t1 = np.array([0.0, 1.0, 0.0])
    t2 = np.cross(mirror, t1)
    x, w = np.polynomial.legendre.leggauss(16)
    edges = np.concatenate([[0.0], np.geomspace(max(r * r * n_dot_v * 0.01, 1e-7), np.pi, n_psi_panels)])
    psi = np.concatenate([lo + (hi - lo) * (x + 1) / 2 for lo, hi in zip(edges[:-1], edges[1:])])
    w_psi = np.concatenate([w * (hi - lo) / 2 for lo, hi in zip(edges[:-1], edges[1:])])
    chi = (np.arange(n_chi) + 0.5) * 2.0 * np.pi / n_chi
    l = (np.cos(psi)[:, None, None] * mirror
         + np.sin(psi)[:, None, None] * (np.cos(chi)[None, :, None] * t1 + np.sin(chi)[None, :, None] * t2))
    n_dot_l = l[..., 2]
    h = l + v
    h /= np.linalg.norm(h, axis=-1, keepdims=True)
    v_dot_h = h @ v
    g = n_dot_v / (n_dot_v * (1 - k) + k) * n_dot_l / (n_dot_l * (1 - k) + k)
    f = np.where(n_dot_l > 0, ggx(h[..., 2], r) * g / (4.0 * n_dot_v), 0.0)
    fc = (1.0 - v_dot_h) ** 5
    dw = (np.sin(psi) * w_psi)[:, None] * (2.0 * np.pi / n_chi)
    return float(((1 - fc) * f * dw).sum()), float((fc * f * dw).sum())


def grid(h: int, w: int):
    """Mitsuba's envmap texel centres (local frame) and solid angles: [h*w, 3], [h*w]."""
    theta = np.arange(h) * np.pi / (h - 1)
    phi = 2.0 * np.pi * (np.arange(w) + 0.5) / w
    T, P = np.meshgrid(theta, phi, indexing="ij")
    d = np.stack([np.sin(P) * np.sin(T), np.cos(T), -np.cos(P) * np.sin(T)], -1).reshape(-1, 3)
    lo = np.clip(theta - np.pi / (2 * (h - 1)), 0, np.pi)
    hi = np.clip(theta + np.pi / (2 * (h - 1)), 0, np.pi)
    dom = np.repeat((np.cos(lo) - np.cos(hi)) * 2.0 * np.pi / w, w)
    return d, dom


def brute_prefilter(img: np.ndarray, dirs: np.ndarray, r: float) -> np.ndarray:
    """∫ L D(h) max(R·l, 0) dl / ∫ D(h) max(R·l, 0) dl as a sum over all texels, [N, 3]."""
    d, dom = grid(*img.shape[:2])
    cos_g = dirs @ d.T
    wgt = ggx(np.sqrt(np.clip((1 + cos_g) / 2, 0, 1)), r) * np.maximum(cos_g, 0) * dom
    return (wgt @ img.reshape(-1, 3)) / wgt.sum(1, keepdims=True)


def brute_irradiance(img: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """E(n) / π = Σ L max(n·l, 0) ΔΩ / π, [N, 3]."""
    d, dom = grid(*img.shape[:2])
    return (np.maximum(normals @ d.T, 0) * dom) @ img.reshape(-1, 3) / np.pi


def smooth_map(h: int, w: int, seed: int = 1) -> np.ndarray:
    d, _ = grid(h, w)
    rng = np.random.default_rng(seed)
    img = np.full((h * w, 3), 0.2)
    for _ in range(12):
        c = rng.normal(size=3)
        c /= np.linalg.norm(c)
        img += rng.random(3) * np.exp(8.0 * (d @ c - 1.0))[:, None]
    return img.reshape(h, w, 3)


SPOT = np.array([0.3, 0.5, -0.8]) / np.linalg.norm([0.3, 0.5, -0.8])


def spot_map(h: int, w: int, sharpness: float = 100.0) -> np.ndarray:
    """Dim background plus a bright spot (peak 50, σ ≈ 1/sqrt(sharpness) rad) at SPOT."""
    d, _ = grid(h, w)
    img = 0.1 + 50.0 * np.exp(sharpness * (d @ SPOT - 1.0))[:, None] * np.array([1.0, 0.8, 0.6])
    return img.reshape(h, w, 3)


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def rotation(axis, degrees) -> mi.ScalarTransform4f:
    return mi.ScalarTransform4f().rotate(list(unit(np.asarray(axis, float))), degrees)


def envmap(img: np.ndarray, **kw) -> mi.Emitter:
    return mi.load_dict({"type": "envmap", "bitmap": mi.Bitmap(np.asarray(img, np.float32)), **kw})


def vec(a: np.ndarray) -> mi.Vector3f:
    return mi.Vector3f(np.ascontiguousarray(a.T, dtype=np.float32))


# ---------------------------------------------------------------------------
# GGX terms and the DFG table
# ---------------------------------------------------------------------------


def test_ggx_terms_are_normalised_and_agree_on_numpy_and_drjit(variant):
    from mi_claygs.shading.ggx import fresnel_schlick, ggx_D, smith_G

    # ∫ D(h) (n·h) dh = 1 (Gauss–Legendre in cos θ_h, graded for narrow lobes).
    x, w = np.polynomial.legendre.leggauss(64)
    for r in (0.1, 0.3, 0.6, 1.0):
        edges = np.concatenate([[0.0], np.geomspace(1e-6, 1.0, 40)])
        u = np.concatenate([lo + (hi - lo) * (x + 1) / 2 for lo, hi in zip(edges[:-1], edges[1:])])
        wu = np.concatenate([w * (hi - lo) / 2 for lo, hi in zip(edges[:-1], edges[1:])])
        mu = 1.0 - u  # cos θ_h, dense near 1
        assert abs(2 * np.pi * np.sum(ggx_D(mu, r) * mu * wu) - 1.0) < 1e-4, r
    rng = np.random.default_rng(0)
    c1, c2, r = rng.random((3, 64)) * 0.98 + 0.01
    for f, args in ((ggx_D, (c1, r)), (smith_G, (c1, c2, r)), (fresnel_schlick, (0.04 + 0 * c1, c2))):
        ref = f(*args)
        got = f(*[mi.Float(a.astype(np.float32)) for a in args]).numpy()
        assert np.allclose(got, ref, rtol=1e-4, atol=1e-6), f.__name__
    assert np.allclose(fresnel_schlick(0.04, 1.0), 0.04) and np.allclose(fresnel_schlick(0.04, 0.0), 1.0)
    assert np.allclose(smith_G(1.0, 1.0, 0.7), 1.0)


def test_dfg_table_matches_brute_force_quadrature(variant):
    """Table entries (at bin centres) vs dense hemisphere quadrature: within 1e-3."""
    from mi_claygs.shading.ggx import dfg_table

    table = dfg_table()
    assert table.shape == (64, 64, 2) and table.dtype == np.float32
    assert dfg_table() is table  # cached in-process
    worst = 0.0
    for i, j in [(2, 3), (3, 20), (6, 45), (12, 20), (20, 10), (32, 32), (45, 55), (63, 0), (55, 63)]:
        a, b = brute_dfg((i + 0.5) / 64, (j + 0.5) / 64)
        worst = max(worst, abs(a - table[i, j, 0]), abs(b - table[i, j, 1]))
    print(f"\nDFG table vs brute force: worst abs error {worst:.2e}")
    assert worst < 1e-3


def test_dfg_lookup_is_bilinear_clamped_and_differentiable(variant):
    from mi_claygs.shading.ggx import DFG, dfg_table

    table = dfg_table(16, 256)
    dfg = DFG(table)
    # bin centres reproduce the table; midpoints average; outside clamps
    i, j = np.meshgrid(np.arange(16), np.arange(16), indexing="ij")
    a, b = dfg.eval(mi.Float(((i + 0.5) / 16).ravel()), mi.Float(((j + 0.5) / 16).ravel()))
    assert np.allclose(a.numpy(), table[..., 0].ravel(), atol=1e-6)
    assert np.allclose(b.numpy(), table[..., 1].ravel(), atol=1e-6)
    a, _ = dfg.eval(mi.Float(3 / 16), mi.Float(5.5 / 16))  # halfway between n·v bins 2 and 3
    assert np.allclose(a.numpy(), 0.5 * (table[2, 5, 0] + table[3, 5, 0]), atol=1e-6)
    a, b = dfg.eval(mi.Float(0.0, 1.0), mi.Float(1.0, 0.0))
    assert np.allclose(a.numpy(), [table[0, -1, 0], table[-1, 0, 0]], atol=1e-6)
    # gradients vs central differences, both inputs
    nv, r = mi.Float(0.37), mi.Float(0.41)
    dr.enable_grad(nv, r)
    a, b = dfg.eval(nv, r)
    dr.backward(a + 2.0 * b)
    eps = 1e-3
    for axis, g in ((0, dr.grad(nv)[0]), (1, dr.grad(r)[0])):
        step = np.array([eps, 0.0] if axis == 0 else [0.0, eps])
        vals = []
        for p in (np.array([0.37, 0.41]) + step, np.array([0.37, 0.41]) - step):
            a, b = dfg.eval(mi.Float(p[0]), mi.Float(p[1]))
            vals.append((a + 2.0 * b)[0])
        fd = (vals[0] - vals[1]) / (2 * eps)
        assert abs(g - fd) < 2e-2 * max(abs(fd), 1e-2), (axis, g, fd)
    with pytest.raises(ValueError, match=r"size=1 must be an integer >= 2"):
        dfg_table(size=1)
    with pytest.raises(ValueError, match=r"table has shape \(4, 4\).*dfg_table"):
        DFG(np.zeros((4, 4)))


# ---------------------------------------------------------------------------
# Environment light
# ---------------------------------------------------------------------------


def test_radiance_matches_mitsuba_envmap_eval(variant):
    """Random directions (and the φ seam) under a non-identity to_world and scale, bilinear included."""
    from mi_claygs.shading.envlight import EnvironmentLight

    rng = np.random.default_rng(0)
    img = rng.random((9, 14, 3)) + 0.05
    to_world = rotation([0.3, 0.5, 0.81], 63.0) @ rotation([1, 0, 0], 90.0)
    em = envmap(img, to_world=to_world, scale=1.7)
    light = EnvironmentLight.from_emitter(em, levels=4)
    lin = np.array(to_world.matrix)[:3, :3]
    theta = rng.uniform(0.01, np.pi - 0.01, 64)
    seam = np.stack([np.zeros(64), np.cos(theta), np.sin(theta)], -1) @ lin.T  # local φ = π (u = 0.5)
    seam0 = np.stack([1e-7 * np.ones(64), np.cos(theta), -np.sin(theta)], -1) @ lin.T  # u ≈ 0
    dirs = np.concatenate([unit(rng.normal(size=(20000, 3))), seam, unit(seam0)])
    si = dr.zeros(mi.SurfaceInteraction3f, len(dirs))
    si.wi = -vec(dirs)
    ref = em.eval(si).numpy()
    got = light.radiance(vec(dirs)).numpy()
    tol = 1e-4 if variant.startswith("llvm") else 5e-3  # CUDA texture units interpolate in 8-bit fixed point
    assert np.abs(got - ref).max() <= tol * np.abs(ref).max()
    # the constant emitter too
    c = mi.load_dict({"type": "constant", "radiance": {"type": "rgb", "value": [0.5, 1.0, 2.0]}})
    lc = EnvironmentLight.from_emitter(c)
    si = dr.zeros(mi.SurfaceInteraction3f, 8)
    si.wi = -vec(dirs[:8])
    assert np.allclose(lc.radiance(vec(dirs[:8])).numpy(), c.eval(si).numpy(), rtol=1e-6)


def test_levels_equal_the_texel_sum_at_level_texels(variant):
    """The DFT-factored operator is exact: each level at its own texels equals the full texel sum."""
    from mi_claygs.shading.envlight import EnvironmentLight

    img = spot_map(15, 25, sharpness=40.0) + np.random.default_rng(1).random((15, 25, 3))  # odd W
    light = EnvironmentLight.from_emitter(envmap(img), levels=5)
    buf = light._buffer.numpy().reshape(-1, 3)
    for spec in light._specs[1:]:
        theta = np.arange(spec.height) * np.pi / (spec.height - 1)
        phi = 2 * np.pi * (spec.stride * np.arange(spec.width) + 0.5) / 25
        T, P = np.meshgrid(theta, phi, indexing="ij")
        dirs = np.stack([np.sin(P) * np.sin(T), np.cos(T), -np.cos(P) * np.sin(T)], -1).reshape(-1, 3)
        ref = brute_prefilter(img, dirs, spec.roughness)
        got = buf[spec.offset:spec.offset + spec.height * spec.width]
        assert np.abs(got - ref).max() < 1e-5 * np.abs(ref).max(), spec


def test_product_backward_and_forward_match_the_dense_operator(variant):
    """Custom-op adjoints vs the explicit texel-sum operator A (slow twin), under a random output gradient."""
    from mi_claygs.shading.envlight import EnvironmentLight

    h, w = 9, 12
    rng = np.random.default_rng(3)
    img = rng.random((h, w, 3))
    light = EnvironmentLight.from_emitter(envmap(img), levels=4)
    rows = [np.eye(h * w)]  # level 0 is the base map
    for spec in light._specs[1:]:
        theta = np.arange(spec.height) * np.pi / (spec.height - 1)
        phi = 2 * np.pi * (spec.stride * np.arange(spec.width) + 0.5) / w
        T, P = np.meshgrid(theta, phi, indexing="ij")
        dirs = np.stack([np.sin(P) * np.sin(T), np.cos(T), -np.cos(P) * np.sin(T)], -1).reshape(-1, 3)
        d, dom = grid(h, w)
        cg = dirs @ d.T
        wgt = ggx(np.sqrt(np.clip((1 + cg) / 2, 0, 1)), spec.roughness) * np.maximum(cg, 0) * dom
        rows.append(wgt / wgt.sum(1, keepdims=True))
    A = np.concatenate(rows)  # [texels of all levels, h*w]
    data = mi.TensorXf(mi.traverse(envmap(img))["data"])
    dr.enable_grad(data)
    light.update(data)
    ybar = rng.normal(size=(A.shape[0], 3))
    dr.backward(dr.sum(light._buffer * mi.Float(ybar.astype(np.float32).ravel())))
    grad = dr.grad(data).numpy()
    assert np.allclose(grad[:, 1:-1].reshape(-1, 3), A.T @ ybar, rtol=1e-4, atol=1e-4)
    assert np.all(grad[:, [0, -1]] == 0)  # halo columns are not read
    # forward mode: a tangent on the texels
    xdot = rng.normal(size=(h, w + 2, 3))
    data = mi.TensorXf(mi.traverse(envmap(img))["data"])
    dr.enable_grad(data)
    dr.set_grad(data, mi.TensorXf(xdot.astype(np.float32)))
    light.update(data)
    ydot = dr.forward_to(light._buffer).numpy().reshape(-1, 3)
    assert np.allclose(ydot, A @ xdot[:, 1:-1].reshape(-1, 3), rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("kind", ["smooth", "spot"])
def test_specular_matches_brute_force_ggx_integration(variant, kind):
    """Prefiltered radiance vs the full GGX-weighted texel sum at the exact roughness.

    64x128 map, 8 levels (r_1 = 0.241, r_2 = 0.306, ...). Measured worst / median
    relative error (|Δ| / value, max over channels) over 300 random + 100 near-spot
    directions, at r = 0.2 (< r_1: blend of base map and level 1), r_2 (a level:
    bilinear error only), 0.5 and 0.9 (between levels):
    smooth map 1.4/0.6%, 0.3/0.1%, 0.9/0.3%, 0.7/0.2%;
    bright spot (peak 500x the background, σ ≈ 2 texels) 22/0.4%, 2.9/0.02%, 3.5/0.9%, 4.5/1.2%.
    """
    from mi_claygs.shading.envlight import EnvironmentLight

    h, w = 64, 128
    img = smooth_map(h, w) if kind == "smooth" else spot_map(h, w)
    light = EnvironmentLight.from_emitter(envmap(img), levels=8)
    rng = np.random.default_rng(5)
    dirs = np.concatenate([unit(rng.normal(size=(300, 3))), unit(SPOT + 0.15 * rng.normal(size=(100, 3)))])
    level_r = light.level_roughness
    cases = {  # roughness: (worst, median) tolerance, ≈ 1.3x the measured values
        0.2: (0.02, 0.008) if kind == "smooth" else (0.3, 0.006),
        level_r[2]: (0.005, 0.002) if kind == "smooth" else (0.04, 0.001),
        0.5: (0.012, 0.004) if kind == "smooth" else (0.05, 0.012),
        0.9: (0.01, 0.003) if kind == "smooth" else (0.06, 0.016),
    }
    report = []
    for r, (tol_max, tol_med) in cases.items():
        got = light.specular(vec(dirs), mi.Float(np.full(len(dirs), r, np.float32))).numpy().T
        ref = brute_prefilter(img, dirs, r)
        err = np.abs(got - ref).max(1) / ref.max(1)
        report.append(f"r={r:.3f}: max {err.max():.4f} median {np.median(err):.4f}")
        assert err.max() < tol_max and np.median(err) < tol_med, report[-1]
    print(f"\n{kind}: " + "; ".join(report))


def test_irradiance_matches_brute_force_cosine_integration(variant):
    """E(n)/π from the r = 1 level vs Σ L max(n·l, 0) ΔΩ / π (relative to the local value).

    Measured worst / median: smooth 0.33% / 0.05%; bright spot 3.5% / 0.1% (at the
    spot's terminator, where bilinear lookup meets the kink of max(n·l, 0)). For
    comparison an SH-9 projection gives 4.4% / 1.0% and 57% / 7.7% on the same maps.
    """
    from mi_claygs.shading.envlight import EnvironmentLight

    rng = np.random.default_rng(6)
    normals = np.concatenate([unit(rng.normal(size=(300, 3))), unit(SPOT + 0.3 * rng.normal(size=(50, 3)))])
    for img, tol in ((smooth_map(32, 64), 0.005), (spot_map(32, 64), 0.05)):
        light = EnvironmentLight.from_emitter(envmap(img), levels=6)
        got = light.irradiance(vec(normals)).numpy().T
        ref = brute_irradiance(img, normals)
        err = np.abs(got - ref).max(1) / ref.max(1)
        print(f"\nirradiance: max rel {err.max():.4f} median {np.median(err):.4f}")
        assert err.max() < tol


def test_white_furnace_and_constant_emitter(variant):
    from mi_claygs.shading.envlight import EnvironmentLight

    rng = np.random.default_rng(7)
    dirs = vec(unit(rng.normal(size=(500, 3))))
    r = mi.Float(rng.random(500).astype(np.float32))
    em = envmap(np.ones((16, 32, 3)), to_world=rotation([1, 1, 0], 30.0))
    light = EnvironmentLight.from_emitter(em, levels=6)
    for out in (light.specular(dirs, r), light.irradiance(dirs), light.radiance(dirs)):
        assert np.abs(out.numpy() - 1.0).max() < 1e-3
    c = mi.load_dict({"type": "constant", "radiance": {"type": "rgb", "value": [0.25, 0.5, 2.0]}})
    light = EnvironmentLight.from_emitter(c)
    for out in (light.specular(dirs, r), light.irradiance(dirs), light.radiance(dirs)):
        assert np.allclose(out.numpy().T, [0.25, 0.5, 2.0], rtol=1e-6)
    light.update(mi.Color3f(-1.0, 1.0, 3.0))  # negative radiance clamps to 0
    assert np.allclose(light.specular(dirs, r).numpy().T, [0.0, 1.0, 3.0])


def test_gradients_match_central_differences(variant):
    """d(loss)/d(texel) for specular + irradiance + radiance + scale vs central differences."""
    from mi_claygs.shading.envlight import EnvironmentLight

    h, w = 12, 20
    rng = np.random.default_rng(8)
    img = rng.random((h, w, 3)) + 0.2
    em = envmap(img, to_world=rotation([0, 0, 1], 20.0))
    light = EnvironmentLight.from_emitter(em, levels=5)
    texels = [(3, 4, 0), (6, 11, 1), (9, 19, 2), (1, 0, 0)]
    d, _ = grid(h, w)
    lin = np.array(rotation([0, 0, 1], 20.0).matrix)[:3, :3]
    aim = np.concatenate([d[j * w + i] + 0.25 * rng.normal(size=(64, 3)) for j, i, _ in texels])
    dirs = vec(unit(unit(aim) @ lin.T))
    rough = mi.Float(rng.uniform(0.0, 1.0, dr.width(dirs)).astype(np.float32))
    weights = mi.Color3f(rng.random((3, dr.width(dirs))).astype(np.float32))
    base = mi.traverse(em)["data"].numpy()

    def loss(tensor, scale=1.0):
        light.update(tensor, scale=mi.Float(scale))
        out = light.specular(dirs, rough) + 0.5 * light.irradiance(dirs) + 0.25 * light.radiance(dirs)
        return dr.sum(dr.sum(out * weights))

    data = mi.TensorXf(base)
    scale = mi.Float(1.0)
    dr.enable_grad(data, scale)
    dr.backward(loss(data, scale))
    grad = dr.grad(data).numpy()
    worst = 0.0
    eps = 0.1
    for j, i, c in texels:
        plus, minus = base.copy(), base.copy()
        plus[j, i + 1, c] += eps
        minus[j, i + 1, c] -= eps
        fd = (loss(mi.TensorXf(plus))[0] - loss(mi.TensorXf(minus))[0]) / (2 * eps)
        worst = max(worst, abs(grad[j, i + 1, c] - fd) / abs(fd))
    fd = (loss(mi.TensorXf(base), 1.05)[0] - loss(mi.TensorXf(base), 0.95)[0]) / 0.1
    worst = max(worst, abs(dr.grad(scale)[0] - fd) / abs(fd))
    print(f"\nenvironment gradients: worst relative error vs central differences {worst:.2e}")
    assert worst < 2e-2

    # ... and w.r.t. the query: direction and roughness (piecewise bilinear, so FD
    # steps stay inside a texel cell)
    light.update(mi.TensorXf(base))
    q = unit(rng.normal(size=(6, 3)))
    qr = np.array([0.15, 0.3, 0.45, 0.6, 0.75, 0.95])
    dv, rv = vec(q), mi.Float(qr.astype(np.float32))
    dr.enable_grad(dv, rv)
    dr.backward(dr.sum(light.specular(dv, rv) + light.irradiance(dv)))
    grads = [dr.grad(dv).numpy().T, dr.grad(rv).numpy()]

    def value(d, r):
        return dr.sum(light.specular(vec(d), mi.Float(r.astype(np.float32)))
                      + light.irradiance(vec(d))).numpy()

    eps = 2e-3
    fd_r = (value(q, qr + eps) - value(q, qr - eps)) / (2 * eps)
    fd_d = np.stack([(value(q + eps * e, qr) - value(q - eps * e, qr)) / (2 * eps) for e in np.eye(3)], -1)
    tangential = grads[0] - (grads[0] * q).sum(1, keepdims=True) * q  # the lookup normalises d
    assert np.abs(grads[1] - fd_r).max() < 2e-2 * np.abs(fd_r).max()
    assert np.abs(tangential - fd_d).max() < 2e-2 * np.abs(fd_d).max()


def test_check_texels_and_bad_input(variant):
    from mi_claygs.shading.envlight import EnvironmentLight, check_texels

    data = np.ones((5, 10, 3), np.float32)
    data[:, 0] = np.nan  # halo columns are ignored
    check_texels(mi.TensorXf(data))
    data[2, 4, 1] = np.nan
    data[3, 5, 0] = np.inf
    with pytest.raises(ValueError, match=r"2 non-finite.*row 2, column 3 \(tensor column 4\), channel 1"):
        check_texels(mi.TensorXf(data))
    with pytest.raises(ValueError, match=r"expected \[H, W \+ 2, C\]"):
        check_texels(np.ones((5, 3)))
    light = EnvironmentLight.from_emitter(envmap(np.ones((6, 8, 3))), levels=3)
    with pytest.raises(ValueError, match=r"data has shape \(6, 12, 3\), expected \(6, 10, 3\).*from_emitter"):
        light.update(mi.TensorXf(np.ones((6, 12, 3), np.float32)))
    with pytest.raises(ValueError, match=r"to_world must be a rotation"):
        EnvironmentLight(6, 8, to_world=mi.ScalarTransform4f().scale(2.0))
    with pytest.raises(ValueError, match=r"levels=1 must be an integer >= 2"):
        EnvironmentLight(6, 8, levels=1)
    with pytest.raises(ValueError, match=r"neither an 'envmap'.*nor a 'constant'"):
        EnvironmentLight.from_emitter(mi.load_dict({"type": "directional", "direction": [0, 0, -1]}))
    # negative texels are clamped to zero at use
    img = np.ones((6, 8, 3))
    img[2, 3] = -5.0
    light = EnvironmentLight.from_emitter(envmap(img), levels=3)
    d, _ = grid(6, 8)
    assert np.abs(light.radiance(vec(d[2 * 8 + 3][None])).numpy()).max() < 1e-5
    assert light.specular(vec(d[2 * 8 + 3][None]), mi.Float(0.7)).numpy().min() > 0.5
