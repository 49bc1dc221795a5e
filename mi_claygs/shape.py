"""The ``surfels`` Mitsuba shape: 2D Gaussian surfels with principled attributes.

The shape is a Python subclass of ``mi.Mesh``: its triangles are a ray-tracing
*proxy* (:mod:`mi_claygs.proxy`: one quad per surfel spanning +-kappa sigma along both
tangents, or one triangle around that ellipse, ``proxy="triangle"``), and the
exact 2DGS ray-plane intersection is recomputed in Dr.Jit by
:mod:`mi_claygs.render.traversal`. The proxy is derived data, rebuilt in
``parameters_changed`` whenever the geometry changes; Mitsuba then rebuilds
the BVH (or, with ``set_own_bvh``, Embree rebuilds the surfels' own, faster).

Because Python plugin classes derive from variant-specific bases, the class is
created per variant by :func:`surfels_class`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from .parameters import GEOMETRY, NAMES, PARAMS, SH, sh_coeff_count
from .proxy import PROXIES, OwnScene, check_proxy, cheaper_proxy, proxy_faces  # noqa: F401 (re-exported)
from .surfels import SurfelSet
from .variants import per_variant
from .properties import prop

_DOC = r"""
Surfels (:monosp:`surfels`)
---------------------------

A set of 2D Gaussian surfels (2DGS) with principled-BSDF attributes.

.. pluginparameters::

 * - filename
   - |string|
   - Surfel PLY file (ours or a 2DGS model; see :mod:`mi_claygs.surfels`).
 * - mesh_filename
   - |string|
   - Instead of ``filename``: initialise ``count`` surfels on this mesh
     (any format trimesh reads), tangent to its surface.
 * - count
   - |int|
   - Number of surfels for ``mesh_filename`` or for the random ball
     initialisation (when neither file is given). (Default: 10000)
 * - radius
   - |float|
   - Radius of the ball for the random initialisation. (Default: 1.0)
 * - seed
   - |int|
   - Random seed of the initialisation. (Default: 0)
 * - sh_degree, ind_degree
   - |int|
   - SH degrees (0..3) of the radiance and indirect-light colours of a
     freshly initialised set (a file keeps its own). (Default: 0, 0)
 * - kappa
   - |float|
   - Cut-off radius of each Gaussian in sigmas; the proxy covers the
     ellipse of +-kappa sigma. (Default: 3.0)
 * - proxy
   - |string|
   - Ray-tracing proxy of each surfel: ``quad`` (two triangles spanning
     +-kappa sigma: the cheaper ray queries) or ``triangle`` (one, circumscribing
     the cut-off ellipse: half the primitives for the BVH to build, the cheaper
     choice where it is rebuilt for every render, as in training). Renders equal
     to float rounding: hits outside the cut-off add nothing and do not count.
     (Default: quad)
 * - own_bvh
   - |bool|
   - Trace the surfels through a BVH of their own (``set_own_bvh``): Embree
     rebuilds it about five times faster than the scene's after a geometry
     change, as in an optimisation loop; the scene must then hold no other shape.
     (Default: false; the optimiser turns it on for CPU variants)
 * - centers
   - |tensor| [N, 3]
   - Surfel centres. *(differentiable, discontinuous)*
 * - quaternions
   - |tensor| [N, 4]
   - Rotations (w, x, y, z), normalised on use. *(differentiable, discontinuous)*
 * - log_scales
   - |tensor| [N, 2]
   - log s_u, log s_v. *(differentiable, discontinuous)*
 * - opacity_logits
   - |tensor| [N]
   - Logit of the opacity. *(differentiable)*
 * - albedo, clay
   - |tensor| [N, 3]
   - Base colour and clay colour, linear, in [0, 1]. *(differentiable)*
 * - metallic, roughness
   - |tensor| [N]
   - In [0, 1]. *(differentiable)*
 * - sh, ind_sh
   - |tensor| [N, K, 3]
   - Radiance and indirect-light SH coefficients. *(differentiable)*

.. code-block:: xml

    <shape type="surfels">
        <string name="filename" value="model.ply"/>
    </shape>
"""

def is_surfels(obj: Any) -> bool:
    """Whether ``obj`` is a ``surfels`` shape (of any variant)."""
    return isinstance(obj, surfels_class.built())


def find_surfels(scene: Any) -> Any:
    """The single ``surfels`` shape of ``scene``.

    Raises:
        ValueError: the scene has none, or more than one.
    """
    found = [s for s in scene.shapes() if is_surfels(s)]
    if len(found) != 1:
        raise ValueError(
            f"mi_claygs: the scene must contain exactly one <shape type=\"surfels\">, found "
            f"{len(found)}; {'add one' if not found else 'merge them into one PLY'}")
    return found[0]


def bounding_radius(shape: Any) -> float:
    """Half the diagonal of ``shape``'s bounding box (the scale of the integrators' ray offsets;
    for surfels the box of their +-kappa sigma squares, whatever the proxy)."""
    bbox = shape.surfel_bbox() if hasattr(shape, "surfel_bbox") else shape.bbox()
    return 0.5 * sum(float(bbox.max[i] - bbox.min[i]) ** 2 for i in range(3)) ** 0.5


def _resolve(path: str) -> Path:
    import mitsuba as mi

    resolved = Path(str(mi.file_resolver().resolve(path)))
    return resolved


@per_variant
def surfels_class() -> type:
    """The ``Surfels`` shape class for the active Mitsuba variant."""
    import drjit as dr
    import mitsuba as mi

    class Surfels(mi.Mesh):
        __doc__ = _DOC

        def __init__(self, props: mi.Properties) -> None:
            kappa = prop(props, "surfels", "kappa", float, 3.0)
            if not (kappa > 0.5 and math.isfinite(kappa)):
                raise ValueError(f"surfels: kappa={kappa} must be a finite number > 0.5 (default 3)")
            proxy = prop(props, "surfels", "proxy", str, "quad")
            corners, tris = check_proxy(proxy)
            surfel_set = _surfels_from_props(props)
            n = len(surfel_set)
            super().__init__(props.id() or "surfels", len(corners) * n, len(tris) * n, props)
            self.kappa = kappa
            self.proxy = proxy
            self._faces_for = -1
            self._in_rebuild = False
            self._own_bvh = False     # see set_own_bvh
            self._trace: Any = None   # the OwnScene of set_own_bvh
            self._surfel_bbox: Any = None
            self.set_surfels(surfel_set)
            if prop(props, "surfels", "own_bvh", bool, False):
                self.set_own_bvh(True)

        # ------------------------------------------------------------ data

        def set_surfels(self, surfels: SurfelSet) -> None:
            """Replaces all surfels (and rebuilds the proxy).

            In a scene, prefer assigning through ``mi.traverse(scene)`` and
            ``params.update()`` so that the scene rebuilds its BVH.
            """
            surfels.validate("surfels")
            if len(surfels) == 0:
                raise ValueError("surfels: the surfel set is empty; a surfels shape needs at least one "
                                 "surfel (check the PLY file or the pruning that emptied it)")
            for name, arr in surfels.as_dict().items():
                setattr(self, name, mi.TensorXf(arr))
            self._rebuild_proxy()

        def set_proxy(self, proxy: str) -> None:
            """Traces the surfels through another proxy (``"triangle"`` or ``"quad"``; renders equal
            to rounding, their cost differs: :func:`cheaper_proxy`). Rebuilds the proxy mesh;
            in a scene, mark a geometry parameter dirty and ``params.update()`` after it so
            that the scene rebuilds its BVH."""
            check_proxy(proxy)
            if proxy == self.proxy:
                return
            self.proxy = proxy
            self._faces_for = -1   # the faces change with the corners
            self._rebuild_proxy()

        def set_own_bvh(self, on: bool = True) -> None:
            """Traces the surfels through a BVH of their own instead of the scene's.

            Mitsuba builds a scene's Embree BVH at its highest quality, from scratch, whenever a
            shape changes: for the surfels' proxy, after every optimiser step (about 80 ms at
            20k surfels on two cores, a third of a 128² step). With ``on``, the proxy
            lives in a private scene of its own, one instanced shape group, whose BVH Embree
            builds at its medium quality, about five times faster and as fast to trace
            (bench/README.md); the shape's own triangles, in the scene, change only with the
            surfel count, so the scene's BVH rebuilds only then. The march
            (:func:`~mi_claygs.render.traversal.march`) then traces the private scene, which
            holds nothing else: the scene must hold no other shape (:meth:`tracing` checks).
            The hits, hence every render and gradient, are the same. Used by the optimiser on
            CPU variants (OptiX rebuilds fast on its own). Turned off, the scene's copy is
            rewritten; in a scene, mark a geometry parameter dirty and ``params.update()`` after
            it so that the scene rebuilds its BVH."""
            on = bool(on)
            if on == self._own_bvh:
                return
            self._own_bvh = on
            self._trace = None
            self._faces_for = -1   # the scene's copy is brought up to date on the next rebuild
            self._rebuild_proxy()

        @property
        def own_bvh(self) -> bool:
            """Whether the surfels trace through a BVH of their own (:meth:`set_own_bvh`)."""
            return self._own_bvh

        def tracing(self, scene: Any) -> tuple[Any, Any, bool]:
            """What the march traces for ``scene``: (the scene to intersect, the pointer its
            surfel hits carry, whether that is the hit's instance rather than its shape)."""
            if not self._own_bvh:
                return scene, mi.ShapePtr(self), False
            shapes = scene.shapes()
            if len(shapes) != 1:
                raise ValueError(f"surfels: traced through a BVH of their own (set_own_bvh), the "
                                 f"scene must hold no other shape, but it holds {len(shapes)}; "
                                 f"call set_own_bvh(False) for a scene with other shapes")
            return self._trace.scene, self._trace.target, True

        @property
        def proxy_shift(self) -> int:
            """``prim_index >> proxy_shift`` is the surfel of a proxy hit."""
            return len(PROXIES[self.proxy][1]).bit_length() - 1

        def surfel_bbox(self) -> Any:
            """The bounding box of the surfels' +-kappa sigma squares (``mi.ScalarBoundingBox3f``):
            the same under either proxy. The quad proxy's mesh is those squares, so its
            ``bbox()``; a triangle proxy's box, larger, and the box of surfels traced through
            their own BVH (whose mesh in the scene may lag) are computed with each rebuild."""
            if self.proxy == "quad" and not self._own_bvh:
                return self.bbox()
            return self._surfel_bbox

        def surfels(self) -> SurfelSet:
            """The current surfels as a NumPy :class:`SurfelSet` (a copy)."""
            return SurfelSet(**{name: np.array(getattr(self, name)) for name in NAMES})

        def surfel_count(self) -> int:
            """Number of surfels N."""
            return int(self.centers.shape[0])

        def sh_degree(self) -> int:
            return int(round(math.sqrt(self.sh.shape[1]))) - 1

        def ind_degree(self) -> int:
            return int(round(math.sqrt(self.ind_sh.shape[1]))) - 1

        # --------------------------------------------------- traverse / update

        def traverse(self, cb: Any) -> None:
            if self._in_rebuild:
                # Internal: expose the mesh buffers to update the proxy.
                super().traverse(cb)
                return
            disc = mi.ParamFlags.Differentiable | mi.ParamFlags.Discontinuous
            for name in NAMES:
                flags = disc if name in GEOMETRY else mi.ParamFlags.Differentiable
                cb.put(name, getattr(self, name), flags)

        def parameters_changed(self, keys: list[str] = []) -> None:
            if self._in_rebuild:
                super().parameters_changed(keys)
                return
            self._check_sizes()
            if not keys or any(k in GEOMETRY for k in keys) \
                    or self._faces_for != self.surfel_count():
                self._rebuild_proxy()

        def _check_sizes(self) -> None:
            n = self.surfel_count()
            for name, p in PARAMS.items():
                arr = getattr(self, name)
                if not isinstance(arr, mi.TensorXf):
                    raise TypeError(f"surfels: parameter {name!r} must be a mi.TensorXf, got {type(arr).__name__}")
                shape = tuple(arr.shape)
                if p.width == SH:
                    ok = len(shape) == 3 and shape[0] == n and shape[2] == 3 and shape[1] in (1, 4, 9, 16)
                    want = "[N, K, 3] with K in 1, 4, 9, 16"
                else:
                    ok = shape == p.shape(n)
                    want = str(list(p.shape(n)))
                if not ok:
                    raise ValueError(
                        f"surfels: parameter {name!r} has shape {list(shape)}, expected {want} "
                        f"(N = {n} from 'centers'); resize every per-surfel parameter together")

        def _rebuild_proxy(self) -> None:
            """Recomputes the proxy from centres, rotations and scales."""
            n = self.surfel_count()
            corners, tris = PROXIES[self.proxy]
            nv, nf = len(corners), len(tris)
            with dr.suspend_grad():
                idx = dr.arange(mi.UInt32, n)
                p = dr.gather(mi.Point3f, self.centers.array, idx)
                tu, tv, _ = frame(dr.gather(mi.Vector4f, self.quaternions.array, idx))
                s = dr.exp(dr.gather(mi.Vector2f, self.log_scales.array, idx)) * self.kappa
                verts = dr.zeros(mi.Float, 3 * nv * n)
                for k, (a, b) in enumerate(corners):
                    dr.scatter(verts, p + tu * (a * s.x) + tv * (b * s.y), nv * idx + k)
                topology = self._faces_for != n
                faces = proxy_faces(self.proxy, n) if topology else None
                # Evaluated and waited for here, where Dr.Jit lets go of the GIL while it waits:
                # Mesh's parameters_changed waits for them holding the GIL, and a scene loading
                # in parallel (mi.load_file) may need that GIL for another Python plugin on the
                # thread pool the kernels wait for (seen: a claygs integrator built meanwhile
                # deadlocked about one load in six).
                dr.eval(verts, *([faces] if topology else []))
                dr.sync_thread()
                if self.proxy != "quad" or self._own_bvh:   # see surfel_bbox
                    reach = dr.abs(tu) * s.x + dr.abs(tv) * s.y   # the square's half-extent
                    lo, hi = p - reach, p + reach
                    dr.eval(lo, hi)
                    box = [dr.min(lo[i]) for i in range(3)] + [dr.max(hi[i]) for i in range(3)]
                    dr.eval(box)
                    self._surfel_bbox = mi.ScalarBoundingBox3f(
                        mi.ScalarPoint3f([c[0] for c in box[:3]]), mi.ScalarPoint3f([c[0] for c in box[3:]]))
                if self._own_bvh:
                    if self._trace is None:
                        self._trace = OwnScene()
                    self._trace.update(verts, faces)
                if topology or not self._own_bvh:
                    params = None
                    self._in_rebuild = True
                    try:
                        params = mi.traverse(self)
                        params["vertex_positions"] = verts
                        if topology:
                            params["faces"] = faces
                        params.update()
                    finally:
                        self._in_rebuild = False
                self._faces_for = n

        def to_string(self) -> str:
            return f"Surfels[count={self.surfel_count()}, kappa={self.kappa}, proxy={self.proxy}, " \
                   f"sh_degree={self.sh_degree()}, ind_degree={self.ind_degree()}]"

    return Surfels


def frame(q: Any) -> tuple[Any, Any, Any]:
    """Tangents t_u, t_v and normal n from quaternions (w, x, y, z) (Dr.Jit Vector4f).

    The quaternion is normalised first; the result are the columns of its
    rotation matrix (same formula as :func:`mi_claygs.rotations.quat_to_matrix`).
    """
    import drjit as dr
    import mitsuba as mi

    q = q * dr.rsqrt(dr.maximum(dr.squared_norm(q), 1e-30))
    w, x, y, z = q.x, q.y, q.z, q.w
    tu = mi.Vector3f(1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y))
    tv = mi.Vector3f(2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x))
    n = mi.Vector3f(2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y))
    return tu, tv, n


def _surfels_from_props(props: Any) -> SurfelSet:
    """Builds the initial surfel set from the plugin's properties."""
    has = props.__contains__
    if has("filename") and has("mesh_filename"):
        raise ValueError("surfels: give either 'filename' (a surfel PLY) or 'mesh_filename', not both")
    seed = prop(props, "surfels", "seed", int, 0)
    if not 0 <= seed < 2 ** 32:
        raise ValueError(f"surfels: seed={seed} must lie in [0, 2^32)")
    sh_degree, ind_degree = (prop(props, "surfels", name, int, 0) for name in ("sh_degree", "ind_degree"))
    for name, d in (("sh_degree", sh_degree), ("ind_degree", ind_degree)):
        if d not in (0, 1, 2, 3):
            raise ValueError(f"surfels: {name}={d} must be 0, 1, 2 or 3")
    if has("filename"):
        name = prop(props, "surfels", "filename", str)
        path = _resolve(name)
        return SurfelSet.load_ply(path)
    count = prop(props, "surfels", "count", int, 10000)
    if not 1 <= count <= MAX_COUNT:
        raise ValueError(f"surfels: count={count} must lie in [1, {MAX_COUNT}]")
    common = dict(sh_degree=sh_degree, ind_degree=ind_degree, seed=seed)
    if has("mesh_filename"):
        name = prop(props, "surfels", "mesh_filename", str)
        path = _resolve(name)
        if not path.is_file():
            raise FileNotFoundError(f"surfels: mesh_filename {name!r} does not exist (resolved to {str(path)!r})")
        return SurfelSet.on_mesh(path, count, **common)
    radius = prop(props, "surfels", "radius", float, 1.0)
    if not radius > 0:
        raise ValueError(f"surfels: radius={radius} must be > 0 (the ball the surfels start in)")
    return SurfelSet.in_sphere(count, radius=radius, **common)


#: The most surfels the plugin initialises by itself (``count``).
MAX_COUNT = 50_000_000


def sh_width(degree: int) -> int:
    """Floats per surfel of an RGB SH of ``degree``."""
    return 3 * sh_coeff_count(degree)
