"""The one table of per-surfel parameters, and everything that derives from it."""

from __future__ import annotations

from dataclasses import fields

import mitsuba as mi
import numpy as np
import pytest

from mi_claygs.parameters import (DEFAULTS, GEOMETRY, LEARNED, NAMES, PARAMS, SH, STARTS, UNIT,
                                  SurfelParam)
from mi_claygs.surfels import SurfelSet


def test_the_surfel_set_holds_the_tables_rows_in_order():
    assert tuple(f.name for f in fields(SurfelSet)) == NAMES


def test_the_optimisers_groups_and_lr_fields_derive_from_the_table():
    from mi_claygs.train.build import learning_rates
    from mi_claygs.train.config import Config

    c = Config()
    # The learning rates the optimiser has always used (3DGS/2DGS's, positions in scene radii).
    assert {f.name: getattr(c.optim, f.name) for f in fields(c.optim)} == {
        "lr_centers": 1.6e-4, "lr_centers_final": 0.01, "lr_quaternions": 1e-3, "lr_log_scales": 5e-3,
        "lr_opacity": 0.05, "lr_albedo": 5e-3, "lr_metallic": 5e-3, "lr_roughness": 5e-3,
        "lr_clay": 5e-3, "lr_ind": 2.5e-3, "lr_env": 1e-2}
    assert {p.lr_field for p in LEARNED} | {"lr_centers_final", "lr_env"} == set(vars(c.optim))
    lrs = learning_rates(c, radius=2.0, clay_params={})
    assert {k.removeprefix("surfels.") for k in lrs if k.startswith("surfels.")} == {p.name for p in LEARNED}
    assert lrs["surfels.centers"] == pytest.approx(PARAMS["centers"].lr * 2.0)
    # The paper's clay colour without a clay branch: the clay is not learned.
    c.data.clay = "none"
    assert "surfels.clay" not in learning_rates(c, radius=1.0, clay_params={})


def test_the_shape_traverses_the_tables_rows(variant):
    from mi_claygs.scene import surfels_shape

    params = mi.traverse(surfels_shape(SurfelSet.in_sphere(5)))
    keys = [k for k in params.keys() if not k.startswith(("vertex_", "faces"))]
    assert tuple(keys) == NAMES
    assert GEOMETRY == ("centers", "quaternions", "log_scales")
    for name in NAMES:
        discontinuous = bool(params.flags(name) & int(mi.ParamFlags.Discontinuous))
        assert discontinuous == (name in GEOMETRY), name


def test_defaults_starts_and_ranges():
    assert DEFAULTS == {"albedo": 0.5, "metallic": 0.0, "roughness": 0.5, "clay": 0.8}
    s = SurfelSet.create(np.zeros((2, 3)), scales=0.1)
    for name, value in DEFAULTS.items():
        assert np.all(getattr(s, name) == np.float32(value)), name
    assert set(STARTS) == set(DEFAULTS) and STARTS["metallic"] == 0.5 and STARTS["roughness"] == 0.4
    assert set(UNIT) == {"albedo", "metallic", "roughness", "clay"}
    with pytest.raises(ValueError, match="roughness must lie in \\[0, 1\\]"):
        SurfelSet.create(np.zeros((2, 3)), scales=0.1, roughness=1.5)
    assert PARAMS["sh"].width == SH and PARAMS["sh"].shape(4, 9) == (4, 9, 3)
    assert SurfelParam("x", 3, "").shape(4) == (4, 3) and SurfelParam("y", 1, "").shape(4) == (4,)
    with pytest.raises(ValueError, match="needs its K"):
        PARAMS["ind_sh"].shape(4)
