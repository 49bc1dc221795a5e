"""The surfels' ray-tracing proxy: the triangles that stand for each surfel in a BVH.

A proxy covers each surfel's cut-off disk (a quad spanning +-kappa sigma along both tangents, or
the one triangle whose incircle that disk is); the march (:mod:`mi_claygs.render.traversal`)
recomputes the exact intersection at every proxy hit, so the proxy decides what a render costs,
not what it computes. :class:`OwnScene` is the private scene in which the surfels can keep their
proxy with a BVH of their own (``Surfels.set_own_bvh``).
"""

from __future__ import annotations

import math
from typing import Any

_R3 = math.sqrt(3.0)

#: Each proxy's corners (in units of kappa sigma along the two tangents) and triangles. Both
#: cover the unit disk: the quad's square, the equilateral triangle whose incircle it is.
PROXIES: dict[str, tuple[tuple[tuple[float, float], ...], tuple[tuple[int, int, int], ...]]] = {
    "triangle": (((0.0, 2.0), (-_R3, -1.0), (_R3, -1.0)), ((0, 1, 2),)),
    "quad": (((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)), ((0, 1, 2), (0, 2, 3))),
}


def check_proxy(proxy: str) -> tuple:
    """``PROXIES[proxy]`` (its corners and triangles), or a one-line error naming the choices."""
    if proxy not in PROXIES:
        raise ValueError(f"surfels: proxy={proxy!r} is not one of {', '.join(PROXIES)} (default quad)")
    return PROXIES[proxy]


def cheaper_proxy(rays: int, surfels: int) -> str:
    """The proxy under which a render of ``rays`` rays over ``surfels`` surfels that rebuilds the
    proxy first (as every training step does) costs less: ``"triangle"`` (half the primitives
    for Embree to build) while the surfels number at least twice the rays, else ``"quad"`` (its
    corners reach less far out, so each ray query meets fewer of them). The factor two and the
    measurements behind it: docs/results.md, "Iteration speed"."""
    return "triangle" if surfels >= 2 * rays else "quad"




def proxy_faces(proxy: str, n: int) -> Any:
    """The proxy's faces for ``n`` surfels (a flat UInt32 of vertex indices, corners of surfel i
    at ``i * len(corners) + k``)."""
    import drjit as dr
    import mitsuba as mi

    corners, tris = PROXIES[proxy]
    nv, nf = len(corners), len(tris)
    idx = dr.arange(mi.UInt32, n)
    faces = dr.zeros(mi.UInt32, 3 * nf * n)
    for k, tri in enumerate(tris):
        dr.scatter(faces, mi.Vector3u(nv * idx + tri[0], nv * idx + tri[1], nv * idx + tri[2]),
                   nf * idx + k)
    return faces


def own_bvh_pays() -> bool:
    """Whether the surfels' own BVH (``Surfels.set_own_bvh``) makes the active variant's
    rebuilds cheaper: on CPU variants (Embree) it does; OptiX rebuilds fast on its own."""
    import mitsuba as mi

    return mi.variant().startswith("llvm")


class OwnScene:
    """A private scene holding one proxy mesh in an instanced shape group: Embree builds a shape
    group's BVH at its medium quality, about five times faster than a scene's own (which Mitsuba
    builds at its highest), and it traces as fast (docs/results.md, "Iteration speed").

    Attributes:
        scene: the private ``mi.Scene`` (its one shape is the instance), None before the first
            :meth:`update`.
        target: the instance's ``mi.ShapePtr``, which its hits carry as ``instance``.
    """

    def __init__(self) -> None:
        self.scene: Any = None
        self.target: Any = None

    def update(self, verts: Any, faces: Any) -> None:
        """Writes the proxy: with ``faces`` (the topology changed: another count or proxy) the
        scene is built anew, else its vertices are replaced and Embree rebuilds its BVH.
        ``verts`` and ``faces`` are evaluated."""
        import drjit as dr
        import mitsuba as mi

        if faces is not None:
            mesh = mi.Mesh("surfel_proxy", dr.width(verts) // 3, dr.width(faces) // 3)
            mp = mi.traverse(mesh)
            mp["vertex_positions"] = verts
            mp["faces"] = faces
            mp.update()
            self.scene = mi.load_dict({
                "type": "scene", "group": {"type": "shapegroup", "proxy": mesh},
                "instance": {"type": "instance", "shapegroup": {"type": "ref", "id": "group"}}})
            self.target = mi.ShapePtr(self.scene.shapes()[0])
            return
        if self.scene is None:
            raise RuntimeError("OwnScene.update(): the first update needs the faces")
        params = mi.traverse(self.scene)
        params["group.proxy.vertex_positions"] = verts
        params.update()
