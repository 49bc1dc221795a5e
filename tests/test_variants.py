"""The per-variant class factory (:mod:`mi_claygs.variants`) and the plugin classes built by it."""

from __future__ import annotations

import mitsuba as mi
import numpy as np

import mi_claygs
from mi_claygs.render.base import integrator_base
from mi_claygs.render.clay import clay_integrator_class
from mi_claygs.render.reflective import reflective_integrator_class
from mi_claygs.scene import surfel_scene
from mi_claygs.shape import find_surfels, is_surfels, surfels_class
from mi_claygs.surfels import SurfelSet
from mi_claygs.variants import PerVariant, per_variant

#: A variant other than llvm_ad_rgb that any Mitsuba wheel ships (the factory itself does not
#: care what the class derives from, so a scalar variant serves).
OTHER = "scalar_rgb"


def test_a_class_is_built_once_per_variant_and_cached(llvm):
    calls: list[str] = []

    @per_variant
    def thing_class() -> type:
        """The Thing class."""
        calls.append(mi.variant())
        return type("Thing", (), {})

    assert isinstance(thing_class, PerVariant)
    assert thing_class.__name__ == "thing_class" and thing_class.__doc__ == "The Thing class."
    assert thing_class.built() == ()
    first = thing_class()
    assert thing_class() is first and calls == ["llvm_ad_rgb"]
    assert thing_class.built() == (first,)
    try:
        mi.set_variant(OTHER)
        other = thing_class()
        assert other is not first and thing_class() is other
    finally:
        mi.set_variant("llvm_ad_rgb")
    assert thing_class() is first and calls == ["llvm_ad_rgb", OTHER]
    assert set(thing_class.built()) == {first, other}


def test_plugin_classes_come_from_the_factory(variant):
    for factory in (surfels_class, integrator_base, clay_integrator_class, reflective_integrator_class):
        assert isinstance(factory, PerVariant)
        assert factory() is factory() and factory() in factory.built()
    assert issubclass(clay_integrator_class(), integrator_base())
    assert issubclass(reflective_integrator_class(), integrator_base())
    # Registering again (as after every mi.set_variant) keeps the variant's classes.
    before = reflective_integrator_class()
    mi_claygs.register()
    assert reflective_integrator_class() is before
    assert isinstance(mi.load_dict({"type": "claygs"}), before)


def test_is_surfels_tells_the_shape_from_other_objects(variant):
    s = SurfelSet.create(np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.2]]), scales=0.1,
                         normals=np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]))
    scene = surfel_scene(s, integrator={"type": "claygs_clay"})
    shape = find_surfels(scene)
    assert is_surfels(shape) and isinstance(shape, surfels_class())
    other = mi.load_dict({"type": "rectangle"})
    assert not is_surfels(other) and not is_surfels(scene) and not is_surfels(None)
