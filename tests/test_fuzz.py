"""Fuzzing the input boundaries (hypothesis): malformed PLY files, plugin properties, dataset
JSON and configuration values. The contract at every boundary: a clear error of our own (naming
the file, property or field), or a correct result - never a foreign exception, a crash, a hang
or a non-finite output."""

from __future__ import annotations

import json
import math
import shutil
import warnings
from dataclasses import fields, replace
from pathlib import Path

import mitsuba as mi
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from mi_claygs.data.dataset import DatasetError
from mi_claygs.ply import REQUIRED_2DGS
from mi_claygs.properties import plugin_error_message
from mi_claygs.surfels import SurfelFileError, SurfelSet

#: Examples per property: enough to reach every branch of these small parsers, few enough
#: for CI (each example is milliseconds to a fraction of a second).
EXAMPLES = 300
FUZZ = settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

#: Values that break naive code: NaN, infinities, huge and tiny numbers, zero, negatives.
NASTY = st.sampled_from([math.nan, math.inf, -math.inf, 1e30, -1e30, 1e-30, 0.0, -1.0, 1.0, 200.0])
NUMBERS = st.one_of(NASTY, st.floats(-5, 5, allow_nan=False))
#: Our own error types (all ValueError subclasses with messages that name the input).
OURS = (SurfelFileError, DatasetError, ValueError)


# ------------------------------------------------------------------ PLY files

PLY_NAMES = list(REQUIRED_2DGS) + ["scale_2", "nx", "ny", "nz", "f_rest_0", "f_rest_1", "f_rest_2",
                                   "albedo_0", "albedo_1", "albedo_2", "metallic", "roughness",
                                   "clay_0", "ind_0", "ind_1", "ind_2"]


@st.composite
def ply_columns(draw) -> dict[str, np.ndarray]:
    n = draw(st.integers(0, 6))
    names = draw(st.lists(st.sampled_from(PLY_NAMES), unique=True, min_size=1, max_size=len(PLY_NAMES)))
    if draw(st.booleans()):   # usually a full 2DGS layout, so the checks beyond it run too
        names = list(dict.fromkeys(list(REQUIRED_2DGS) + names))
    cols = {}
    for name in names:
        base = draw(st.floats(-2, 2, allow_nan=False))
        col = np.full(n, base, np.float32) + np.arange(n, dtype=np.float32) * 0.01
        if n and draw(st.integers(0, 3)) == 0:
            col[draw(st.integers(0, n - 1))] = draw(NASTY)
        cols[name] = col
    return cols


@FUZZ
@given(cols=ply_columns())
def test_a_surfel_ply_loads_correctly_or_is_refused(tmp_path_factory, cols):
    from plyfile import PlyData, PlyElement

    path = tmp_path_factory.mktemp("ply") / "s.ply"
    n = len(next(iter(cols.values())))
    data = np.empty(n, dtype=[(k, "f4") for k in cols])
    for k, v in cols.items():
        data[k] = v
    PlyData([PlyElement.describe(data, "vertex")]).write(str(path))
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")   # 3DGS conversions and suspicious values are warned about
            s = SurfelSet.load_ply(path)
    except SurfelFileError as e:
        assert str(path) in str(e)
        return
    assert len(s) > 0
    for name, arr in s.as_dict().items():
        assert np.isfinite(arr).all(), name
    assert np.all(np.abs(s.log_scales) <= 40)


# ------------------------------------------------------------ plugin properties

PLUGIN_PROPS = {
    "surfels": ["kappa", "count", "radius", "seed", "sh_degree", "ind_degree", "filename", "mesh_filename"],
    "claygs_clay": ["aovs", "max_hits", "min_transmittance", "alpha_max", "near", "far"],
    "claygs": ["aovs", "indirect", "visibility", "visibility_soft", "smooth_normal", "clay_reflectance",
               "clay_light", "clay_shading", "clay_albedo", "clay_shadows", "clay_transfer",
               "clay_transfer_rays", "clay_transfer_offset", "clay_light_init", "energy_conserving",
               "env_levels", "ray_offset", "max_hits", "near", "far"],
}
VALUES = st.one_of(NASTY, st.integers(-3, 300), st.booleans(),
                   st.sampled_from(["", "big", "sh", "forward", "surfels", "alpha,depth", "none", "nope.ply"]))


@FUZZ
@given(plugin=st.sampled_from(sorted(PLUGIN_PROPS)), data=st.data())
def test_plugin_properties_load_or_name_the_property(variant, plugin, data):
    names = data.draw(st.lists(st.sampled_from(PLUGIN_PROPS[plugin]), unique=True, min_size=1, max_size=3))
    props = {name: data.draw(VALUES) for name in names}
    if plugin == "surfels" and "count" not in props and not {"filename", "mesh_filename"} & set(props):
        props["count"] = 8
    try:
        obj = mi.load_dict({"type": plugin, **props})
    except Exception as e:   # Mitsuba wraps the plugin's error (with its traceback): ours is its line
        line = plugin_error_message(e)
        assert line.startswith((f"{plugin}:", "MarchOptions:", "mi_claygs:", "surfel file")), line
        assert "\n" not in line
        return
    assert obj is not None


# ------------------------------------------------------------------ dataset JSON

@pytest.fixture(scope="module")
def nerf_dataset(tmp_path_factory, variant) -> Path:
    from mi_claygs.synth.scene import default_scene_config, render_dataset

    out = tmp_path_factory.mktemp("nerf") / "s"
    render_dataset(replace(default_scene_config(), views=2, test_views=1, width=16, height=16, spp=1,
                           clay_spp=1, max_depth=1), out, progress=False)
    return out


JSON_VALUES = st.one_of(NASTY, st.integers(-2, 40), st.text(max_size=4), st.none(), st.just([]),
                        st.just([[1, 0], [0, 1]]), st.just({}))


@FUZZ
@given(data=st.data())
def test_a_nerf_json_loads_or_names_the_file(nerf_dataset, tmp_path_factory, data):
    from mi_claygs.data.loaders import load_dataset

    root = tmp_path_factory.mktemp("j") / "s"
    shutil.copytree(nerf_dataset, root)
    meta = json.loads((root / "transforms_train.json").read_text())
    where = data.draw(st.sampled_from(["top", "frame"]))
    target = meta if where == "top" else meta["frames"][0]
    key = data.draw(st.sampled_from(["camera_angle_x", "fl_x", "w", "h", "cx", "frames", "file_path",
                                     "transform_matrix"]))
    if data.draw(st.booleans()) and key in target:
        del target[key]
    else:
        target[key] = data.draw(JSON_VALUES)
    (root / "transforms_train.json").write_text(json.dumps(meta))
    try:
        ds = load_dataset(root)
    except OURS as e:
        assert "transforms_train.json" in str(e) or str(root) in str(e), str(e)
        return
    for v in ds.train:
        assert np.isfinite(v.camera.K).all() and np.isfinite(v.camera.c2w).all()


# ---------------------------------------------------------------- configuration

def _numeric_fields():
    from mi_claygs.train.config import Config

    out = []
    for _, section in Config().sections():
        out += [f.name for f in fields(section) if isinstance(f.default, (int, float)) and not isinstance(f.default, bool)]
    return out


@FUZZ
@given(data=st.data())
def test_configuration_values_validate_or_name_the_field(data):
    from mi_claygs.train.config import Config
    from mi_claygs.train.config_io import apply_overrides

    names = data.draw(st.lists(st.sampled_from(_numeric_fields()), unique=True, min_size=1, max_size=3))
    values = {n: data.draw(st.one_of(NASTY, st.integers(-2, 5000), st.text(max_size=3))) for n in names}
    try:
        c = apply_overrides(Config(), values, source="fuzz").validate()
    except ValueError as e:
        assert any(n in str(e) for n in names) or "config:" in str(e), str(e)
        return
    for _, section in c.sections():
        for f in fields(section):
            v = getattr(section, f.name)
            if isinstance(v, float):
                assert math.isfinite(v), f.name
