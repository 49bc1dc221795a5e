"""The options of the shaded clay and the one place that says which of them combine.

The ``claygs`` integrator reads its ``clay_*`` properties into a :class:`ClayShadingOptions`
(:func:`read_clay_options`); the trainer's configuration can build the same object from its
own fields and pass its errors on in its own spelling (``spell``: ``--clay-shading`` instead of
``clay_shading``). The module needs neither Dr.Jit nor a Mitsuba variant.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Callable, NoReturn

from ..properties import prop

if TYPE_CHECKING:
    import mitsuba as mi

#: The values each choice option takes (the first is the default).
CLAY_CHOICES: dict[str, tuple[str, ...]] = {
    "light": ("environment", "sh"),
    "shading": ("deferred", "forward"),
    "albedo": ("constant", "surfels"),
}


def property_name(option: str) -> str:
    """The ``claygs`` property of the :class:`ClayShadingOptions` field ``option``
    (``"shading"`` -> ``"clay_shading"``): the default spelling of the validation's messages."""
    return f"clay_{option}"


@dataclass(frozen=True)
class ClayShadingOptions:
    """How the ``claygs`` integrator shades its clay (see its ``clay_*`` properties).

    Attributes:
        reflectance: rho of the white Lambertian clay, in [0, 1]; 0 renders the principled
            surface instead (and refuses the ``sh`` light, forward shading and shadows).
        light: ``"environment"`` (the scene's) or ``"sh"`` (the clay's own learnable
            degree-2 SH of E/pi).
        light_init: the uniform radiance the ``sh`` light starts as (>= 0).
        shading: ``"deferred"`` (once per pixel at the blended normal) or ``"forward"`` (at
            each hit's own normal, then blended).
        albedo: ``"constant"`` (``reflectance`` for every hit) or ``"surfels"`` (each hit's
            clay colour; forward shading only).
        shadows: shadow the clay with one traced ray per sample, filled by one bounce.
        transfer: shadow the forward-shaded clay and add one bounce from a precomputed
            per-surfel radiance transfer.
        transfer_rays: rays per surfel side of the transfer (>= 1).
        transfer_offset: origin offset of the transfer rays from the surfel's centre, in world
            units (> 0); ``None``: 3% of the surfels' bounding-sphere radius.
    """

    reflectance: float = 0.0
    light: str = "environment"
    light_init: float = 1.0
    shading: str = "deferred"
    albedo: str = "constant"
    shadows: bool = False
    transfer: bool = False
    transfer_rays: int = 32
    transfer_offset: float | None = None

    @property
    def enabled(self) -> bool:
        """Whether the integrator renders shaded clay (``reflectance`` > 0)."""
        return self.reflectance > 0.0

    def validate(self, spell: Callable[[str], str] = property_name, *,
                 prefix: str = "claygs", enable: str | None = None) -> ClayShadingOptions:
        """Checks every value and which options combine.

        Args:
            spell: how the messages name a field (``"shading"``); by default the integrator's
                property, ``clay_shading``. A command line passes e.g.
                ``lambda f: "--clay-" + f.replace("_", "-")``.
            prefix: what the messages start with (``"claygs: ..."``).
            enable: how the messages tell the user to turn the shaded clay on (default: ``set
                clay_reflectance > 0``, in ``spell``'s words); a command line may have its own
                switch (``add --clay-branch shaded``).

        Returns:
            ``self``, valid.

        Raises:
            ValueError: the first problem, naming the options involved (through ``spell``)
                and the fix.
        """
        s = spell
        on = enable or f"set {s('reflectance')} > 0"
        also = f"(and {enable or s('reflectance') + ' > 0'})"

        def fail(text: str) -> NoReturn:
            raise ValueError(f"{prefix}: {text}")

        def choice(option: str) -> None:
            value = getattr(self, option)
            if value not in CLAY_CHOICES[option]:
                fail(f"{s(option)}={value!r} is not one of {', '.join(CLAY_CHOICES[option])}")

        if not 0.0 <= self.reflectance <= 1.0:
            fail(f"{s('reflectance')}={self.reflectance} must lie in [0, 1]")
        choice("light")
        if self.light == "sh":
            if not self.enabled:
                fail(f'{s("light")}="sh" lights the shaded clay; {on}')
            if not self.light_init >= 0.0:
                fail(f"{s('light_init')}={self.light_init} must be >= 0")
        choice("shading")
        if self.shading == "forward" and not self.enabled:
            fail(f'{s("shading")}="forward" shades the shaded clay; {on}')
        if self.shadows and not self.enabled:
            fail(f"{s('shadows')} shadows the shaded clay; {on}")
        choice("albedo")
        if self.albedo == "surfels" and self.shading != "forward":
            fail(f'{s("albedo")}="surfels" gives each hit of the forward-shaded clay its own '
                 f'reflectance; set {s("shading")}="forward" {also}')
        if self.albedo == "surfels" and self.shadows:
            fail(f'{s("albedo")}="surfels" and {s("shadows")} do not combine; set {s("albedo")}='
                 f'"constant" or drop {s("shadows")} ({s("transfer")} shadows the forward-shaded clay)')
        if self.transfer_offset is not None and not self.transfer_offset > 0:
            fail(f"{s('transfer_offset')}={self.transfer_offset} must be > 0 (rays from the "
                 "surfel's own centre start inside its layer; leave it out for 3% of the "
                 "surfels' bounding radius)")
        if self.transfer and not self.enabled:
            fail(f"{s('transfer')} shadows the shaded clay; {on}")
        if self.transfer and self.shading != "forward":
            fail(f'{s("transfer")} shadows the forward-shaded clay; set {s("shading")}="forward" '
                 f'{also}')
        if self.transfer and self.shadows:
            fail(f"{s('transfer')} and {s('shadows')} both shadow the clay; choose one")
        if self.transfer_rays < 1:
            fail(f"{s('transfer_rays')}={self.transfer_rays} must be >= 1")
        return self


def read_clay_options(props: mi.Properties) -> ClayShadingOptions:
    """The ``clay_*`` properties of a ``claygs`` integrator, validated (unset ones: the
    defaults of :class:`ClayShadingOptions`).

    Raises:
        ValueError: a bad value or combination, naming the properties (``claygs: ...``).
    """
    d = ClayShadingOptions()

    def get(option: str, kind: type) -> Any:
        return prop(props, "claygs", property_name(option), kind, getattr(d, option))

    return ClayShadingOptions(
        reflectance=get("reflectance", float), light=get("light", str),
        light_init=get("light_init", float), shading=get("shading", str),
        albedo=get("albedo", str), shadows=get("shadows", bool), transfer=get("transfer", bool),
        transfer_rays=get("transfer_rays", int), transfer_offset=get("transfer_offset", float),
    ).validate()
