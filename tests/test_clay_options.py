"""The one place that says which clay-shading options combine (:mod:`mi_claygs.render.clay_options`),
in the plugin's spelling and in another (a command line's)."""

from __future__ import annotations

import dataclasses

import mitsuba as mi
import pytest

from mi_claygs.render.clay_options import CLAY_CHOICES, ClayShadingOptions, property_name

SHADED = dict(reflectance=0.8)
FORWARD = dict(reflectance=0.8, shading="forward")

#: (options, the plugin's message) for every rule.
BAD = [
    (dict(reflectance=1.5), "clay_reflectance=1.5 must lie in [0, 1]"),
    (dict(reflectance=float("nan")), "clay_reflectance=nan must lie in [0, 1]"),
    (dict(light="lamp"), "clay_light='lamp' is not one of environment, sh"),
    (dict(light="sh"), 'clay_light="sh" lights the shaded clay; set clay_reflectance > 0'),
    (dict(SHADED, light="sh", light_init=-1.0), "clay_light_init=-1.0 must be >= 0"),
    (dict(shading="early"), "clay_shading='early' is not one of deferred, forward"),
    (dict(shading="forward"), 'clay_shading="forward" shades the shaded clay; set clay_reflectance > 0'),
    (dict(shadows=True), "clay_shadows shadows the shaded clay; set clay_reflectance > 0"),
    (dict(SHADED, albedo="learned"), "clay_albedo='learned' is not one of constant, surfels"),
    (dict(SHADED, albedo="surfels"), 'clay_albedo="surfels" gives each hit of the forward-shaded clay '
                                     'its own reflectance; set clay_shading="forward" (and '
                                     'clay_reflectance > 0)'),
    (dict(FORWARD, albedo="surfels", shadows=True), 'clay_albedo="surfels" and clay_shadows do not '
                                                    'combine; set clay_albedo="constant" or drop '
                                                    'clay_shadows (clay_transfer shadows the '
                                                    'forward-shaded clay)'),
    (dict(FORWARD, transfer=True, transfer_offset=0.0), "clay_transfer_offset=0.0 must be > 0 (rays "
                                                        "from the surfel's own centre start inside "
                                                        "its layer; leave it out for 3% of the "
                                                        "surfels' bounding radius)"),
    (dict(SHADED, transfer=True), 'clay_transfer shadows the forward-shaded clay; set '
                                  'clay_shading="forward" (and clay_reflectance > 0)'),
    (dict(FORWARD, transfer=True, shadows=True), "clay_transfer and clay_shadows both shadow the "
                                                 "clay; choose one"),
    (dict(FORWARD, transfer=True, transfer_rays=0), "clay_transfer_rays=0 must be >= 1"),
]


@pytest.mark.parametrize("options, message", BAD)
def test_each_rule_names_the_plugins_properties(options, message):
    with pytest.raises(ValueError) as info:
        ClayShadingOptions(**options).validate()
    assert str(info.value) == f"claygs: {message}"


def test_another_spelling_and_prefix_name_the_same_rules():
    def cli(option: str) -> str:
        return "--clay-" + option.replace("_", "-")

    with pytest.raises(ValueError) as info:
        ClayShadingOptions(**FORWARD, transfer=True, shadows=True).validate(cli, prefix="config")
    assert str(info.value) == "config: --clay-transfer and --clay-shadows both shadow the clay; choose one"
    with pytest.raises(ValueError, match="^config: --clay-light='lamp' is not one of environment, sh$"):
        ClayShadingOptions(light="lamp").validate(cli, prefix="config")


@pytest.mark.parametrize("options", [
    {}, SHADED, dict(SHADED, light="sh", light_init=0.0), FORWARD,
    dict(FORWARD, light="sh", albedo="surfels", transfer=True, transfer_rays=1, transfer_offset=0.05),
    dict(SHADED, shadows=True), dict(light_init=-1.0),   # the light's start only counts for "sh"
])
def test_valid_options_pass(options):
    o = ClayShadingOptions(**options)
    assert o.validate() is o
    assert o.enabled == (o.reflectance > 0)


def test_options_are_frozen_with_the_plugins_defaults():
    o = ClayShadingOptions()
    with pytest.raises(dataclasses.FrozenInstanceError):
        o.reflectance = 0.5   # type: ignore[misc]
    assert not o.enabled and o.transfer_offset is None and o.transfer_rays == 32
    assert all(getattr(o, name) == values[0] for name, values in CLAY_CHOICES.items())
    assert property_name("transfer_offset") == "clay_transfer_offset"


def test_the_plugin_reads_its_properties_into_the_options(variant):
    """... and keeps them as its attributes, named as the properties (what the trainer reads)."""
    props = {"type": "claygs", "clay_reflectance": 0.8, "clay_light": "sh", "clay_light_init": 0.5,
             "clay_shading": "forward", "clay_albedo": "surfels", "clay_transfer": True,
             "clay_transfer_rays": 4, "clay_transfer_offset": 0.02}

    def options(integrator) -> ClayShadingOptions:
        return ClayShadingOptions(**{f.name: getattr(integrator, property_name(f.name))
                                     for f in dataclasses.fields(ClayShadingOptions)})

    assert options(mi.load_dict(props)) == ClayShadingOptions(
        reflectance=0.8, light="sh", light_init=0.5, shading="forward", albedo="surfels",
        shadows=False, transfer=True, transfer_rays=4, transfer_offset=0.02)
    assert options(mi.load_dict({"type": "claygs"})) == ClayShadingOptions()
    with pytest.raises(Exception, match="claygs: clay_transfer_rays=0 must be >= 1"):
        mi.load_dict({**props, "clay_transfer_rays": 0})
