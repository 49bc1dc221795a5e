"""``mi-claygs-validate``: a synth dataset and an XML scene end to end (tiny: 32², 16 spp), the
report folder's files, and its one-line errors (no Blender, an occupied --out, a bad SCENE)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from mi_claygs import validate
from mi_claygs.blender import sources

from test_blender_physics import blender_or_skip


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    from mi_claygs.synth.__main__ import main as synth

    out = tmp_path_factory.mktemp("ds") / "gold"
    assert synth(["--out", str(out), "--mesh", "sphere", "--material", "gold", "--views", "1",
                  "--test-views", "2", "--res", "32", "--spp", "8", "--clay-spp", "8",
                  "--max-depth", "3", "-q"]) == 0
    return out


def test_no_blender_is_one_clear_line_and_nothing_written(dataset, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MI_CLAYGS_BLENDER_VENV", str(tmp_path / "no-venv"))
    monkeypatch.setenv("PATH", str(tmp_path))  # no `blender` either
    out = tmp_path / "report"
    with pytest.raises(SystemExit) as exc:
        validate.main([str(dataset), "--out", str(out), "-q"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no Blender found" in err and "--setup-blender" in err
    assert not out.exists() and not list(tmp_path.glob(".report*"))
    with pytest.raises(SystemExit):
        validate.main([str(dataset), "--out", str(out), "--blender", str(tmp_path / "blender")])
    assert "no such file" in capsys.readouterr().err


def test_bad_scene_and_occupied_out_are_refused(dataset, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        validate.main([str(tmp_path), "--out", str(tmp_path / "r")])
    assert exc.value.code == 2 and "neither a dataset" in capsys.readouterr().err
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "mine.txt").write_text("keep")
    with pytest.raises(SystemExit):
        validate.main([str(dataset), "--out", str(busy)])
    assert "--force" in capsys.readouterr().err and (busy / "mine.txt").read_text() == "keep"
    with pytest.raises(SystemExit):
        validate.main([str(dataset), "--out", str(tmp_path / "r"), "--what", "rgb,colour"])
    assert "--what" in capsys.readouterr().err


def test_validate_a_synth_dataset(dataset, tmp_path, capsys):
    blender_or_skip()
    out = tmp_path / "report"
    assert validate.main([str(dataset), "--out", str(out), "--views", "all", "--spp", "16",
                          "--threads", "2", "-q"]) == 0
    report = json.loads((out / "report.json").read_text())
    assert report["scene"]["kind"] == "dataset" and report["settings"]["views"] == 2
    assert set(report["summary"]) == {"rgb", "clay", "normal", "depth", "alpha"}
    for v in report["views"]:
        assert (out / v["picture"]).is_file()
        for ch, entry in v["channels"].items():
            assert (entry.get("noise_floor") is not None) == (ch not in ("normal", "depth")), ch
            assert entry["mitsuba_noise_floor"] is not None, ch
    # Geometry agrees far beyond noise: the same mesh, cameras and depth convention.
    assert report["summary"]["normal"]["mitsuba_vs_blender"]["mean_angle_deg"] < 1.0
    assert report["summary"]["depth"]["mitsuba_vs_blender"]["mean_abs"] < 0.01
    md = (out / "report.md").read_text()
    assert "| rgb |" in md and "![view 0" in md and "agrees (mean" in md
    assert not list(tmp_path.glob(".report*"))  # the temporary folder is gone
    assert validate.main([str(dataset), "--out", str(out), "--views", "1", "--spp", "8",
                          "--what", "rgb", "--force", "-q"]) == 0
    assert json.loads((out / "report.json").read_text())["settings"]["channels"] == ["rgb"]


XML = """<scene version="3.0.0">
  <integrator type="path"><integer name="max_depth" value="3"/></integrator>
  <shape type="ply" id="ball">
    <string name="filename" value="{mesh}"/>
    <bsdf type="principled">
      <rgb name="base_color" value="0.9, 0.6, 0.3"/>
      <float name="metallic" value="1"/><float name="roughness" value="0.25"/>
    </bsdf>
  </shape>
  <shape type="ply" id="floor_ball">
    <string name="filename" value="{mesh}"/>
    <transform name="to_world"><scale value="0.3"/><translate x="0.9" y="0.9" z="-0.5"/></transform>
    <bsdf type="diffuse"><rgb name="reflectance" value="0.2, 0.5, 0.8"/></bsdf>
  </shape>
  <emitter type="envmap">
    <string name="filename" value="{env}"/>
    <float name="scale" value="1.5"/>
    <transform name="to_world"><rotate x="1" angle="90"/><rotate z="1" angle="130"/></transform>
  </emitter>
  <sensor type="perspective">
    <float name="fov" value="40"/>
    <transform name="to_world"><lookat origin="3.5, -2, 1.2" target="0, 0, 0" up="0, 0, 1"/></transform>
    <film type="hdrfilm"><integer name="width" value="32"/><integer name="height" value="24"/></film>
  </sensor>
</scene>
"""


def test_validate_an_xml_scene(tmp_path):
    blender = blender_or_skip()
    import mitsuba as mi
    import trimesh

    from mi_claygs.blender import validation
    from mi_claygs.imageio import write_exr
    from mi_claygs.synth.environments import studio_map
    from mi_claygs.synth.meshes import write_ply

    mi.set_variant("llvm_ad_rgb")
    mesh = write_ply(tmp_path / "ball.ply", trimesh.creation.icosphere(4))
    env = write_exr(tmp_path / "env.exr", studio_map(256))
    xml = tmp_path / "scene.xml"
    xml.write_text(XML.format(mesh=mesh, env=env))
    scene = sources.load(xml, tmp_path / "work")
    assert scene.kind == "xml" and len(scene.objects) == 2 and scene.max_depth == 3
    by_name = {o.name: o for o in scene.objects}
    assert by_name["floor_ball"].material.diffuse == pytest.approx((0.2, 0.5, 0.8))
    assert by_name["ball"].material.principled.metallic == 1.0
    assert scene.environment.strength == pytest.approx(1.5)
    assert (scene.cameras[0].width, scene.cameras[0].height) == (32, 24)
    report = validation.validate(scene, tmp_path / "out", blender=blender, spp=32,
                                 channels=("rgb", "alpha"), threads=2, progress=False)
    s = report["summary"]["rgb"]
    # A non-trivial environment rotation, a scaled and moved second object, a non-square film.
    assert s["mitsuba_vs_blender"]["psnr"] > s["expected"]["psnr"] - 2.0, s
    assert np.isfinite(report["summary"]["alpha"]["mitsuba_vs_blender"]["psnr"])


def test_a_failing_cycles_job_is_one_error_naming_it(tmp_path):
    blender = blender_or_skip()
    from mi_claygs.blender import runner

    job = tmp_path / "job.json"
    job.write_text(json.dumps({"objects": [{"mesh": str(tmp_path / "missing.npz"), "materials": {}}],
                               "environment": {"kind": "constant"}, "cameras": [],
                               "settings": {"spp": 1, "max_bounces": 1}, "renders": []}))
    with pytest.raises(runner.BlenderError, match=r"Cycles failed on .*job\.json .*missing\.npz"):
        runner.run_job(blender, job)


def test_geometry_verdicts_use_mitsubas_own_noise():
    """A pixel's normal is an average over its footprint: on a rough mesh two renders of the
    same renderer differ by a degree or more, and that is noise, not a convention."""
    from mi_claygs.blender.report import verdict

    def entry(v, floor):
        return {"mitsuba_vs_blender": {"mean_angle_deg": v},
                "mitsuba_noise_floor": {"mean_angle_deg": floor}}
    assert verdict(entry(0.05, 0.01), "normal").startswith("agrees")
    assert verdict(entry(1.2, 1.6), "normal").startswith("at the noise floor")
    assert verdict(entry(3.0, 1.0), "normal").startswith("differs")
    assert verdict({"mitsuba_vs_blender": {"psnr": 30.0}, "expected": {"psnr": 35.0}}, "rgb") \
        .startswith("5.0 dB below")
