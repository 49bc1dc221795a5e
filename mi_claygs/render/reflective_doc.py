"""The plugin documentation of the ``claygs`` integrator (its parameters, in Mitsuba's format),
kept apart from the code of :mod:`mi_claygs.render.reflective`."""

REFLECTIVE_DOC = r"""
Reflective surfels (:monosp:`claygs`)
-------------------------------------

Split-sum GGX shading of ``surfels`` under the scene's ``envmap`` (or
``constant``) emitter, with ray-traced visibility and indirect light.

.. pluginparameters::

 * - aovs
   - |string|
   - Extra AOVs, comma separated (Default: none): ``diffuse``, ``specular``
     (RGB), ``visibility`` (chi), ``indirect`` (L_ind, RGB), and the
     G-buffer ``albedo``, ``metallic``, ``roughness``, ``normal`` (blended),
     ``alpha``, ``depth`` (expected), ``median_depth`` (2DGS's median depth,
     0 without hits; differentiable, as in ``claygs_clay``) and ``distortion``
     (the 2DGS depth distortion, as ``claygs_clay`` computes it).
 * - indirect
   - |string|
   - ``sh`` (per-surfel indirect SH ``ind_sh`` evaluated at each surfel's
     reflected direction, alpha-blended along the camera ray: the paper),
     ``traced`` (the ``ind_sh`` colours of the surfels met along the
     reflected ray, evaluated towards the surface point, composited), or
     ``off`` (L_ind = 0). (Default: ``sh``)
 * - visibility
   - |string|
   - ``surfels`` (transmittance of the surfels along the reflected ray),
     ``mesh`` (a mesh set with ``visibility_mesh`` or
     :meth:`set_visibility_mesh`), or ``off`` (chi = 1). (Default: ``surfels``)
 * - visibility_soft
   - |bool|
   - chi = transmittance (differentiable) instead of transmittance > 0.5.
     (Default: false)
 * - visibility_mesh
   - |string|
   - Mesh file (any trimesh format) for ``visibility="mesh"``.
 * - ray_offset
   - |float|
   - Offset of the reflected rays' origin along the normal, in world units
     (Default: 1% of the surfels' bounding-sphere radius).
 * - smooth_normal
   - |float|
   - lam of N_smooth = (1 - lam) sg(N) + lam N used in the environment
     lookup, in [0, 1]. (Default: 1)
 * - clay_reflectance
   - |float|
   - If > 0, render *shaded clay* instead of the principled surface: a
     Lambertian surface of this reflectance lit by the environment's
     irradiance at the (smooth) normal, N_s. Unlike the ``claygs_clay``
     colour, it depends on the normals, so clay images constrain them.
     (Default: 0, off)
 * - clay_light
   - |string|
   - The light of the shaded clay: ``environment`` (the scene's environment,
     shared with the reflective branch: right when the clay images were
     rendered under the same light) or ``sh`` (its own irradiance, a
     learnable degree-2 SH ``clay_light_sh`` of E/pi, [9, 3], traversed by
     ``mi.traverse(integrator)``: for clay images from a translation model,
     whose light is not the scene's). (Default: ``environment``)
 * - clay_shading
   - |string|
   - Where the shaded clay is shaded: ``deferred`` (once per pixel, at the
     blended normal N_s) or ``forward`` (at each surfel's own normal, then
     blended: rho sum_i w_i E(N_s,i) / pi, as a clay image of a pixel that
     straddles two surfaces holds the blend of their shadings). Forward
     shading blends the nine degree-2 SH basis values of each normal and
     applies the light's SH after the blend, so its cost is nine channels
     per hit; the ``environment`` light is then its degree-2 SH projection
     (irradiance is nearly band-limited to it), and the clamp at 0 acts on
     the blend. (Default: ``deferred``)
 * - clay_albedo
   - |string|
   - The reflectance of the forward-shaded clay: ``constant``
     (``clay_reflectance`` for every hit) or ``surfels`` (each hit's own clay
     colour, the mean of its three channels, learnable: rho_i E(N_s,i) / pi
     per hit). A clay image is the radiosity of a white Lambertian surface,
     view-independent like a surfel's clay colour, and it holds self-shadowing
     and inter-reflection that the unshadowed shading cannot; the per-surfel
     reflectance can hold them instead of bent normals. The ``albedo`` AOV is
     then the blended rho_i (premultiplied by alpha), for a prior that keeps it
     near ``clay_reflectance``. Needs ``clay_shading="forward"``. (Default:
     ``constant``)
 * - clay_transfer
   - |bool|
   - Shadow the forward-shaded clay and add one bounce of clay light, from a
     per-surfel radiance transfer: for both sides of every surfel,
     ``clay_transfer_rays`` stratified cosine-distributed rays through the
     surfels give P_k = mean occ [(pi/A_l) Y_k(w) - rho Y_k(n_h)], and the hit
     is shaded with sum_k c_k [Y_k(N_s) - P_k] (see
     :mod:`mi_claygs.render.transfer`). Computed when the surfel count changes
     or on :meth:`update_clay_transfer`; not differentiated. Noise-free, unlike
     ``clay_shadows``. Needs ``clay_shading="forward"``. (Default: false)
 * - clay_transfer_rays
   - |int|
   - Rays per surfel side of ``clay_transfer``. (Default: 32)
 * - clay_transfer_offset
   - |float|
   - Offset of the ``clay_transfer`` rays' origin from the surfel's centre
     along its normal, in world units. Larger than ``ray_offset``: trained
     surfels lie in stacks a little deeper than 1% of the radius, and rays
     from that close shadow each surfel with its own layer (measured on a
     trained torus of bounding radius 1.6: the residual of the best-fitting
     clay light 0.054 from 0.9% of it, 0.034 from 2.5% and from 6%,
     unshadowed 0.031). Must be positive. (Default: 3% of the surfels'
     bounding-sphere radius)
 * - clay_light_init
   - |float|
   - The uniform radiance the ``sh`` clay light starts as; ignored with
     ``environment``. (Default: 1)
 * - clay_shadows
   - |bool|
   - Shadow the shaded clay and fill the shadow with one bounce of clay
     light, as a path-traced clay image of a non-convex object has them.
     Each sample traces one cosine-distributed ray about N_s through the
     surfels; with their opacity ``occ`` and blended normal ``n_h`` along it,
     the clay is rho [E(N_s) (1 - occ) + occ rho E(n_h)] / pi: the
     irradiance times this sample's visibility, plus the light the clay it
     hits reflects (itself unshadowed). ``occ`` and ``n_h`` are not
     differentiated. (Default: false)
 * - energy_conserving
   - |bool|
   - Weight the diffuse term by 1 - S so that a white, non-metallic object in
     a white furnace reflects exactly 1; false gives the paper's plain sum.
     (Default: true)
 * - env_levels
   - |int|
   - Number of prefiltered levels of the environment. (Default: 8)
 * - max_hits, min_transmittance, alpha_max
   - |int|, |float|, |float|
   - Traversal options, as for ``claygs_clay``.
 * - near, far
   - |float|
   - Planes of the ``distortion`` AOV's depth mapping, as for ``claygs_clay``.
     (Default: 0.2, 100)

.. code-block:: xml

    <integrator type="claygs">
        <string name="indirect" value="sh"/>
        <string name="visibility" value="surfels"/>
    </integrator>
"""
