"""Plugin properties of the wrong type name the property and how to write it."""

from __future__ import annotations

import mitsuba as mi
import pytest

from gradcheck import messages
from mi_claygs.properties import prop


@pytest.mark.parametrize("plugin, name, value, what", [
    ({"type": "surfels", "count": 4}, "kappa", "big", 'surfels: property "kappa" = \'big\' must be a number'),
    ({"type": "surfels"}, "count", 2.5, 'property "count" = 2.5 must be an integer'),
    ({"type": "surfels", "count": 4}, "radius", float("inf"), 'property "radius" = inf must be a number'),
    ({"type": "claygs"}, "visibility_soft", "false", 'claygs: property "visibility_soft" = \'false\' must be true or false'),
    ({"type": "claygs"}, "clay_reflectance", "0.8", 'property "clay_reflectance" = \'0.8\' must be a number'),
    ({"type": "claygs_clay"}, "max_hits", "many", 'claygs_clay: property "max_hits" = \'many\' must be an integer'),
    ({"type": "claygs_clay"}, "aovs", 3, 'property "aovs" = 3 must be a string'),
])
def test_a_property_of_the_wrong_type_is_named(variant, plugin, name, value, what):
    with pytest.raises(Exception) as info:
        mi.load_dict({**plugin, name: value})
    assert any(what in m for m in messages(info.value)), messages(info.value)


def test_xml_scenes_get_the_same_message(variant, tmp_path):
    xml = tmp_path / "s.xml"
    xml.write_text('<scene version="3.0.0"><shape type="surfels"><integer name="count" value="4"/>'
                   '<string name="kappa" value="big"/></shape></scene>')
    with pytest.raises(Exception) as info:
        mi.load_file(str(xml))
    assert any('property "kappa" = \'big\' must be a number, e.g. <float name="kappa" value="1.0"/>' in m
               for m in messages(info.value))


def test_prop_reads_each_kind_and_defaults():
    props = {"f": 2, "i": 3.0, "b": True, "s": "x"}
    assert prop(props, "p", "f", float) == 2.0 and isinstance(prop(props, "p", "f", float), float)
    assert prop(props, "p", "i", int) == 3 and prop(props, "p", "b", bool) is True
    assert prop(props, "p", "s", str) == "x" and prop(props, "p", "missing", int, 7) == 7
    with pytest.raises(ValueError, match='p: property "missing" is required'):
        prop(props, "p", "missing", str)
    with pytest.raises(ValueError, match="must be true or false"):
        prop({"b": 1}, "p", "b", bool)
