"""Optional Debian assets (blender-data HDRs, libcgal-demo meshes): skipped when absent."""

from __future__ import annotations

import pytest

from mi_claygs.synth import assets


def test_courtyard_environment_found_when_installed(tmp_path):
    path = assets.find_environment("courtyard")
    if path is None:
        pytest.skip("blender-data not installed/extracted (see mi_claygs.synth.assets)")
    from mi_claygs.synth.environments import resolve_environment

    env = resolve_environment("courtyard", out_dir=tmp_path)
    assert env.kind == "envmap" and (tmp_path / "env_courtyard.exr").is_file()


def test_armadillo_mesh_found_when_installed(tmp_path):
    if not assets.mesh_archives():
        pytest.skip("libcgal-demo not installed/extracted (see mi_claygs.synth.assets)")
    from mi_claygs.synth.meshes import load_mesh

    mesh, info = load_mesh("armadillo")
    assert len(mesh.faces) > 1000 and info["source"].endswith("armadillo.off")
