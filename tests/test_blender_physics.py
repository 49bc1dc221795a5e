"""Mitsuba against Cycles at the noise floor: a metal sphere, a glossy dielectric sphere and
clay, through the whole validation (``validation.validate``) at 32², 64 spp.

"The noise floor" here is what noise alone gives between the two renderers: each renderer's
PSNR against itself with another seed, combined (``compare.expected_psnr``). Measured on this
machine (2 views, 32², 64 spp; docs/blender.md): metal rgb at it (33.87 vs 33.88 dB), clay
0.4 dB below (Blender's clay is 2.5% darker than Lambertian 0.8; Mitsuba's principled clay
2.6 dB), the red plastic 0.5 dB (Mitsuba's principled diffuse is Burley, Cycles' Lambertian).
A rotated environment or a mirrored camera drops the PSNR by more than 5 dB.
"""

from __future__ import annotations

import json
import os
from dataclasses import replace

import numpy as np
import pytest

from mi_claygs.blender import conventions as cv
from mi_claygs.blender import runner, validation
from mi_claygs.blender.probe import sphere
from mi_claygs.blender.scene import Environment, Material, Scene
from mi_claygs.data.cameras import Camera
from mi_claygs.imageio import write_exr
from mi_claygs.metrics import psnr

RES, SPP = 32, 64


def blender_or_skip() -> runner.Blender:
    """The Blender of ``--blender auto``; without one the test is skipped, or fails in CI
    (``CI`` set: ``bash setup.sh --with all`` installs one)."""
    try:
        return runner.find_blender("auto")
    except runner.BlenderError as err:
        if os.environ.get("CI"):
            pytest.fail(f"CI must have a Blender (setup.d/blender.sh): {err}")
        pytest.skip(f"no Blender here: {err}")


def _scene(tmp_path, material: Material) -> Scene:
    from mi_claygs.synth.environments import studio_map

    env = write_exr(tmp_path / "studio.exr", studio_map(256))
    cams = tuple(Camera.look_at(o, [0, 0, 0], [0, 0, 1], fov_deg=40, width=RES, height=RES)
                 for o in ([4.0, 0.0, 0.6], [-1.5, -3.6, 1.4]))
    return Scene((sphere(material, subdivisions=5),), Environment("envmap", str(env)), cams,
                 max_depth=4, source="sphere")


def _gap(report: dict, channel: str) -> float:
    s = report["summary"][channel]
    return s["expected"]["psnr"] - s["mitsuba_vs_blender"]["psnr"]


@pytest.fixture(scope="module")
def metal(tmp_path_factory):
    blender = blender_or_skip()
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    tmp = tmp_path_factory.mktemp("metal")
    scene = _scene(tmp, Material(principled=cv.Principled((0.95, 0.64, 0.54), 1.0, 0.2)))
    report = validation.validate(scene, tmp / "out", blender=blender, spp=SPP,
                                 channels=("rgb", "clay", "alpha"), threads=2, progress=False)
    return scene, tmp / "out", report


def test_metal_sphere_matches_cycles_at_the_noise_floor(metal):
    _, out, report = metal
    for ch in ("rgb", "alpha"):
        assert _gap(report, ch) < 1.5, (ch, report["summary"][ch])
    assert report["summary"]["rgb"]["expected"]["psnr"] > 30  # the floor itself is meaningful
    assert json.loads((out / "report.json").read_text())["summary"] == report["summary"]
    md = (out / "report.md").read_text()
    assert "noise floor" in md and "view_0.png" in md and (out / "view_1.png").is_file()


def test_clay_matches_blender_clay_and_principled_clay_does_not(metal):
    _, _, report = metal
    clay = report["summary"]["clay"]
    assert _gap(report, "clay") < 1.5, clay
    # Mitsuba's principled at the clay settings (Burley diffuse) is measurably further off.
    assert clay["principled_clay_vs_blender"]["psnr"] < clay["mitsuba_vs_blender"]["psnr"] - 1.0


def test_a_convention_regression_fails_loudly(metal, tmp_path):
    """The same Cycles renders against Mitsuba with the environment turned by 30°, or with the
    camera mirrored: far below the floor."""
    scene, out, report = metal
    from mi_claygs.blender.compare import display

    blender_rgba = [runner.read_render(out / "renders" / f"view_{i}_object_seed0.exr")
                    for i in range(len(scene.cameras))]
    turned = replace(scene, environment=replace(scene.environment, rotation_deg=30.0))
    mits, _ = validation.render_mitsuba(turned, tmp_path, spp=SPP, seed=5, clay=False, aovs=False)
    expected = report["summary"]["rgb"]["expected"]["psnr"]
    for b, m in zip(blender_rgba, mits):
        assert psnr(display(m.rgba), display(b)) < expected - 5
        mirrored = display(b)[:, ::-1]
        assert psnr(display(m.rgba), mirrored) < expected - 5


def test_glossy_dielectric_sphere(tmp_path):
    blender = blender_or_skip()
    import mitsuba as mi

    mi.set_variant("llvm_ad_rgb")
    scene = _scene(tmp_path, Material(principled=cv.Principled((0.7, 0.08, 0.06), 0.0, 0.15, 0.5)))
    report = validation.validate(scene, tmp_path / "out", blender=blender, spp=SPP,
                                 channels=("rgb",), threads=2, progress=False)
    # Burley (Mitsuba) vs Lambert (Cycles) diffuse under the glossy coat: a known gap, 0.5 dB
    # at this noise level (2.3 dB at 128², 256 spp: docs/blender.md).
    assert _gap(report, "rgb") < 3.0, report["summary"]["rgb"]
    assert np.isfinite(report["summary"]["rgb"]["noise_floor"]["psnr"])
