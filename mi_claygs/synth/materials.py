"""Material presets of the synthetic scenes (Mitsuba ``principled``) and the clay BSDF."""

from __future__ import annotations

from dataclasses import asdict, dataclass

# Clay = white matte: Mitsuba's Lambertian ``diffuse`` of reflectance CLAY_REFLECTANCE (0.8, the
# one value, in mi_claygs.parameters) matches Blender's Principled "metallic 0, roughness 1" clay
# within ~3 % (DESIGN.md); Mitsuba's own ``principled`` clay (Burley diffuse) is ~10 % off.
from ..parameters import CLAY_REFLECTANCE


@dataclass(frozen=True)
class Material:
    """A ``principled`` BSDF (Mitsuba's roughness is perceptual: GGX alpha = roughness²).

    Attributes:
        base_color: linear RGB in [0, 1].
        metallic: 0 (dielectric) .. 1 (metal).
        roughness: 0 (mirror) .. 1.
        specular: dielectric Fresnel strength (0.5 = IOR 1.5).
        anisotropic: 0 .. 1 (brushed look).
    """

    base_color: tuple[float, float, float] = (0.8, 0.8, 0.8)
    metallic: float = 1.0
    roughness: float = 0.1
    specular: float = 0.5
    anisotropic: float = 0.0

    def __post_init__(self) -> None:
        if len(self.base_color) != 3 or not all(0.0 <= c <= 1.0 for c in self.base_color):
            raise ValueError(f"Material: base_color={self.base_color} must be 3 values in [0, 1]")
        for k in ("metallic", "roughness", "specular", "anisotropic"):
            v = getattr(self, k)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"Material: {k}={v} must be in [0, 1]")

    def bsdf_dict(self) -> dict:
        """``mi.load_dict`` description of the BSDF."""
        d = {"type": "principled",
             "base_color": {"type": "rgb", "value": list(self.base_color)},
             "metallic": self.metallic, "roughness": self.roughness,
             "specular": self.specular}
        if self.anisotropic > 0:
            d["anisotropic"] = self.anisotropic
        return d

    def to_json(self) -> dict:
        return asdict(self)


#: Named presets (``--material``); colours are linear (gold: measured F0).
PRESETS: dict[str, Material] = {
    "gold": Material((1.0, 0.766, 0.336), metallic=1.0, roughness=0.15),
    "chrome": Material((0.95, 0.95, 0.95), metallic=1.0, roughness=0.05),
    "brushed-metal": Material((0.8, 0.8, 0.82), metallic=1.0, roughness=0.35, anisotropic=0.8),
    "glossy-plastic": Material((0.7, 0.08, 0.06), metallic=0.0, roughness=0.12, specular=0.6),
    "dark-ceramic": Material((0.04, 0.04, 0.05), metallic=0.0, roughness=0.06, specular=0.6),
}


def clay_bsdf_dict(reflectance: float = CLAY_REFLECTANCE) -> dict:
    """The clay material: Lambertian white, the match of Blender's Principled clay
    (:func:`mi_claygs.blender.conventions.clay_bsdf`)."""
    from ..blender.conventions import clay_bsdf

    return clay_bsdf(reflectance)


def resolve_material(name: str | None, *, base_color: tuple[float, float, float] | None = None,
                     metallic: float | None = None, roughness: float | None = None) -> Material:
    """A preset by ``name`` with optional overrides, or an explicit material (``name=None``).

    Raises:
        ValueError: unknown preset (lists the presets).
    """
    if name is not None and name not in PRESETS:
        raise ValueError(f"--material {name!r} is not a preset; use one of {sorted(PRESETS)} "
                         f"or give --base-color/--metallic/--roughness.")
    m = PRESETS[name] if name is not None else Material()
    from dataclasses import replace

    over = {k: v for k, v in (("base_color", base_color), ("metallic", metallic),
                              ("roughness", roughness)) if v is not None}
    return replace(m, **over)
