"""The orientation probe: cameras on each axis, a mirror sphere in a map with a coloured disc
around each axis (made with Blender's documented formula), a marker off the axes. Pins the
camera and environment conventions in Cycles and in Mitsuba: a regression fails loudly."""

from __future__ import annotations

import numpy as np
import pytest

from mi_claygs.blender import probe
from mi_claygs.blender.compare import from_blender
from mi_claygs.blender.validation import render_mitsuba

from test_blender_physics import blender_or_skip

RES = 32
#: Which axis colour a camera on each axis sees at the mirror's centre (it reflects itself).
SEEN = [0, 1, 2, 3, 4, 5]
#: With the environment turned by +90° about Z, what was at -Y is now at +X, +X at +Y, ...
SEEN_ROT90 = [3, 2, 0, 1, 4, 5]


def _centre_colours(rgba_by_view: list[np.ndarray]) -> np.ndarray:
    c = RES // 2
    return np.array([r[c - 1:c + 1, c - 1:c + 1, :3].mean((0, 1)) for r in rgba_by_view])


def _check_colours(colours: np.ndarray, expected: list[int], who: str) -> None:
    for view, (got, k) in enumerate(zip(colours, expected)):
        want = probe.AXIS_COLOURS[k]
        assert np.argmax(got) == np.argmax(want) and np.allclose(got, want, rtol=0.2, atol=0.05), (
            f"{who}, camera {view}: the mirror's centre shows {np.round(got, 3)}, expected the "
            f"colour of axis {k} {want}: the camera or environment convention is off")


def _check_marker(depths: list[np.ndarray], scene, who: str) -> None:
    for view, (d, cam) in enumerate(zip(depths, scene.cameras)):
        uv, z = cam.project(np.array([probe.MARKER]))
        i, j = (int(x) for x in uv[0])
        want = np.linalg.norm(cam.center - np.array(probe.MARKER)) - 0.18
        assert 0 <= i < RES and 0 <= j < RES and z[0] > 0
        got = d[j, i]
        assert abs(got - want) < 0.05, (f"{who}, camera {view}: depth {got:.3f} at the marker's "
                                        f"projection ({i}, {j}), expected {want:.3f}")


@pytest.fixture(scope="module")
def probe_renders(tmp_path_factory):
    blender = blender_or_skip()
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    out = {}
    for rot in (0.0, 90.0):
        folder = tmp_path_factory.mktemp(f"probe{int(rot)}")
        scene = probe.probe_scene(folder, RES, rotation_deg=rot)
        if rot:
            scene = scene.subset([0, 1, 2, 3])
        mats = ("object", "depth") if rot == 0 else ("object",)
        cy = probe.render_blender(blender, scene, folder, spp=16, materials=mats)
        mits, _ = render_mitsuba(scene, folder / "mi", spp=16, seed=3, clay=False, aovs=rot == 0)
        out[rot] = (scene, cy, mits)
    return out


def test_probe_environment_orientation_cycles_and_mitsuba(probe_renders):
    scene, cy, mits = probe_renders[0.0]
    n = len(scene.cameras)
    _check_colours(_centre_colours([cy[(i, "object")] for i in range(n)]), SEEN, "Cycles")
    _check_colours(_centre_colours([m.rgba for m in mits]), SEEN, "Mitsuba")


def test_probe_environment_rotation_turns_both_renderers_alike(probe_renders):
    scene, cy, mits = probe_renders[90.0]
    n = len(scene.cameras)
    _check_colours(_centre_colours([cy[(i, "object")] for i in range(n)]), SEEN_ROT90[:n],
                   "Cycles (env +90°)")
    _check_colours(_centre_colours([m.rgba for m in mits]), SEEN_ROT90[:n], "Mitsuba (env +90°)")


def test_probe_cameras_put_the_marker_where_camera_project_does(probe_renders):
    scene, cy, mits = probe_renders[0.0]
    depths = [from_blender(cy[(i, "object")], cam, depth=cy[(i, "depth")]).depth
              for i, cam in enumerate(scene.cameras)]
    _check_marker(depths, scene, "Cycles")
    _check_marker([m.depth for m in mits], scene, "Mitsuba")


def test_small_maps_are_resampled_to_cycles_texel_layout():
    """Mitsuba's rows sit at θ = j π / (H − 1), Cycles' at (j + ½) π / H: a map whose value is
    its row index must come out as Mitsuba's interpolated row index at Cycles' centres."""
    from mi_claygs.blender import conventions as cv

    h = 8
    img = np.repeat(np.arange(h, dtype=np.float32)[:, None, None], 2 * h, 1).repeat(3, 2)
    out = cv.envmap_for_cycles(img)
    ht = cv.CYCLES_ENVMAP_MIN_HEIGHT
    assert out.shape == (ht, 2 * ht, 3)
    want = (np.arange(ht) + 0.5) / ht * (h - 1)
    assert np.allclose(out[:, 0, 0], want, atol=1e-5) and np.allclose(out[:, -1, 1], want, atol=1e-5)
    cols = np.repeat(np.arange(2 * h, dtype=np.float32)[None, :, None], h, 0).repeat(3, 2)
    c = cv.envmap_for_cycles(cols)[0, :, 0]   # both centre column i at u = (i + ½) / W
    x = (np.arange(2 * ht) + 0.5) / (2 * ht) * (2 * h) - 0.5
    inner = (x >= 0) & (x <= 2 * h - 1)
    assert np.allclose(c[inner], x[inner], atol=1e-4)
    big = np.zeros((cv.CYCLES_ENVMAP_MIN_HEIGHT, 2 * cv.CYCLES_ENVMAP_MIN_HEIGHT, 3), np.float32)
    assert cv.envmap_for_cycles(big) is not None and cv.envmap_for_cycles(big).shape == big.shape
