"""Renders a job with Cycles; runs *inside* Blender's Python, not ours.

    blender -b --factory-startup --python cycles_script.py -- JOB.json
    BLENDER_VENV/bin/python cycles_script.py JOB.json          (the PyPI ``bpy`` module)

It imports nothing from mi_claygs (Blender's Python does not have it): the job file, written by
:mod:`mi_claygs.blender.scene`, already holds every convention resolved by
:mod:`mi_claygs.blender.conventions`. Job keys::

    objects      [{"mesh": NPZ (vertices [V,3], faces [F,3], optional normals [V,3]),
                   "materials": {NAME: {"kind": "principled"|"diffuse", ...}}}]
    environment  {"kind": "envmap", "path", "strength", "rotation_euler" (Mapping node, XYZ rad)} | {"kind": "constant",
                  "color", "strength"}
    cameras      [{"matrix_world", "angle_x", "width", "height", "shift_x", "shift_y"}]
    settings     {"spp", "max_bounces", "threads", "cycles": {attribute: value}, "distribution",
                  "view_transform"}
    renders      [{"camera": i, "material": NAME | "normal" | "depth", "seed": s, "out": EXR
                   path, optional "spp"}]

Each render is one multilayer EXR (32-bit) whose ``Combined`` layer is premultiplied linear
RGBA (film transparent). The pass "materials" ``normal`` and ``depth`` are emission shaders
that show the world-space shading normal as (N + 1) / 2 and the planar camera z (Blender's Z
pass) as colour: Blender 5's writer drops the Normal and Z passes of a multilayer EXR saved
from a script, and a shader works the same in every version. Progress goes to stdout
as ``MI_CLAYGS_RENDERED <out>`` lines; a failure as ``MI_CLAYGS_ERROR <message>`` and exit 3.
"""

import json
import math
import os
import sys
import traceback


#: Render "materials" that show a pass instead of shading (see _pass_material).
PASSES = ("normal", "depth")


def _args():
    argv = sys.argv
    rest = argv[argv.index("--") + 1:] if "--" in argv else argv[1:]
    if len(rest) != 1:
        raise SystemExit("cycles_script.py: expected one argument, the job JSON")
    return rest[0]


def _set(obj, name, value):
    if hasattr(obj, name):
        setattr(obj, name, value)


def _input(node, *names):
    for n in names:
        if n in node.inputs:
            return node.inputs[n]
    return None


def _material(bpy, name, desc):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    for n in list(nodes):
        nodes.remove(n)
    out = nodes.new("ShaderNodeOutputMaterial")
    rgba = list(desc["base_color"]) + [1.0]
    if desc["kind"] == "diffuse":
        bsdf = nodes.new("ShaderNodeBsdfDiffuse")
        bsdf.inputs["Color"].default_value = rgba
        bsdf.inputs["Roughness"].default_value = 0.0
    else:
        bsdf = nodes.new("ShaderNodeBsdfPrincipled")
        bsdf.distribution = desc.get("distribution", "GGX")
        _input(bsdf, "Base Color").default_value = rgba
        _input(bsdf, "Metallic").default_value = desc["metallic"]
        _input(bsdf, "Roughness").default_value = desc["roughness"]
        if _input(bsdf, "Specular IOR Level") is not None:      # Blender 4+
            _input(bsdf, "IOR").default_value = desc["ior"]
            _input(bsdf, "Specular IOR Level").default_value = 0.5
        elif _input(bsdf, "Specular") is not None:              # Blender 3
            _input(bsdf, "Specular").default_value = desc["specular"]
        for zero in ("Diffuse Roughness", "Subsurface Weight", "Subsurface", "Coat Weight",
                     "Sheen Weight", "Transmission Weight", "Anisotropic"):
            if _input(bsdf, zero) is not None:
                _input(bsdf, zero).default_value = 0.0
    links.new(bsdf.outputs[0], out.inputs["Surface"])
    return mat


def _pass_material(bpy, which):
    """An emission shader that shows a pass as colour: ``normal`` as (N + 1) / 2 (world space,
    the shading normal), ``depth`` as the planar camera z (Camera Data's View Z Depth)."""
    mat = bpy.data.materials.new(f"pass_{which}")
    mat.use_nodes = True
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    for n in list(nodes):
        nodes.remove(n)
    out = nodes.new("ShaderNodeOutputMaterial")
    emit = nodes.new("ShaderNodeEmission")
    emit.inputs["Strength"].default_value = 1.0
    if which == "normal":
        geo = nodes.new("ShaderNodeNewGeometry")
        half = nodes.new("ShaderNodeVectorMath")
        half.operation = "MULTIPLY_ADD"
        half.inputs[1].default_value = (0.5, 0.5, 0.5)
        half.inputs[2].default_value = (0.5, 0.5, 0.5)
        links.new(geo.outputs["Normal"], half.inputs[0])
        links.new(half.outputs[0], emit.inputs["Color"])
    else:
        cam = nodes.new("ShaderNodeCameraData")
        links.new(cam.outputs["View Z Depth"], emit.inputs["Color"])
    links.new(emit.outputs[0], out.inputs["Surface"])
    return mat


def _mesh(bpy, np, path, name):
    data = np.load(path)
    v, f = data["vertices"].astype(np.float64), data["faces"].astype(np.int64)
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(v.tolist(), [], f.tolist())
    mesh.polygons.foreach_set("use_smooth", [True] * len(f))
    if "normals" in data.files:
        n = data["normals"].astype(np.float64)
        if hasattr(mesh, "use_auto_smooth"):                    # Blender < 4.1
            mesh.use_auto_smooth = True
        mesh.normals_split_custom_set_from_vertices(n.tolist())
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _world(bpy, env):
    world = bpy.data.worlds.new("mi_claygs_world")
    bpy.context.scene.world = world
    world.use_nodes = True
    nodes, links = world.node_tree.nodes, world.node_tree.links
    for n in list(nodes):
        nodes.remove(n)
    bg = nodes.new("ShaderNodeBackground")
    out = nodes.new("ShaderNodeOutputWorld")
    bg.inputs["Strength"].default_value = float(env.get("strength", 1.0))
    if env["kind"] == "envmap":
        tex = nodes.new("ShaderNodeTexEnvironment")
        tex.image = bpy.data.images.load(env["path"])
        for space in ("Linear Rec.709", "Linear"):
            try:
                tex.image.colorspace_settings.name = space
                break
            except TypeError:
                continue
        tex.interpolation = "Linear"
        coord = nodes.new("ShaderNodeTexCoord")
        mapping = nodes.new("ShaderNodeMapping")
        mapping.inputs["Rotation"].default_value = tuple(env.get("rotation_euler", (0.0, 0.0, 0.0)))
        links.new(coord.outputs["Generated"], mapping.inputs["Vector"])
        links.new(mapping.outputs["Vector"], tex.inputs["Vector"])
        links.new(tex.outputs["Color"], bg.inputs["Color"])
    else:
        bg.inputs["Color"].default_value = list(env.get("color", [1.0, 1.0, 1.0])) + [1.0]
    links.new(bg.outputs["Background"], out.inputs["Surface"])


def _camera(bpy, Matrix, desc):
    cam = bpy.data.cameras.new("cam")
    cam.sensor_fit = "HORIZONTAL"
    cam.angle = desc["angle_x"]
    cam.shift_x, cam.shift_y = desc.get("shift_x", 0.0), desc.get("shift_y", 0.0)
    cam.clip_start, cam.clip_end = 1e-3, 1e5
    obj = bpy.data.objects.new("cam", cam)
    bpy.context.scene.collection.objects.link(obj)
    obj.matrix_world = Matrix(desc["matrix_world"])
    return obj


def _settings(bpy, scene, s):
    scene.render.engine = "CYCLES"
    cy = scene.cycles
    for k, v in s.get("cycles", {}).items():
        _set(cy, k, v)
    cy.samples = int(s["spp"])
    for k in ("max_bounces", "diffuse_bounces", "glossy_bounces", "transmission_bounces",
              "volume_bounces", "transparent_max_bounces"):
        _set(cy, k, int(s["max_bounces"]))
    scene.render.film_transparent = True
    scene.render.use_persistent_data = True      # keep the synced scene between the renders
    scene.render.resolution_percentage = 100
    if s.get("threads"):
        scene.render.threads_mode = "FIXED"
        scene.render.threads = int(s["threads"])
    try:
        scene.view_settings.view_transform = s.get("view_transform", "Standard")
    except TypeError:
        pass
    im = scene.render.image_settings
    if hasattr(im, "media_type"):                               # Blender 5
        im.media_type = "MULTI_LAYER_IMAGE"
    im.file_format = "OPEN_EXR_MULTILAYER"
    im.color_depth = "32"
    im.exr_codec = "ZIP"


def main():
    import bpy
    import numpy as np
    from mathutils import Matrix

    with open(_args(), encoding="utf-8") as f:
        job = json.load(f)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    _settings(bpy, scene, job["settings"])
    _world(bpy, job["environment"])
    objects = []
    for k, o in enumerate(job["objects"]):
        obj = _mesh(bpy, np, o["mesh"], f"object{k}")
        mats = {name: _material(bpy, f"{name}{k}", d) for name, d in o["materials"].items()}
        obj.data.materials.append(None)
        objects.append((obj, mats))
    cams = [_camera(bpy, Matrix, c) for c in job["cameras"]]
    passes = {w: _pass_material(bpy, w) for w in PASSES}
    for r in job["renders"]:
        for obj, mats in objects:
            obj.data.materials[0] = passes.get(r["material"]) or mats[r["material"]]
        scene.cycles.samples = int(r.get("spp", job["settings"]["spp"]))
        c = job["cameras"][r["camera"]]
        scene.camera = cams[r["camera"]]
        scene.render.resolution_x, scene.render.resolution_y = c["width"], c["height"]
        scene.cycles.seed = int(r["seed"])
        scene.render.filepath = r["out"]
        bpy.ops.render.render(write_still=True)
        if not os.path.isfile(r["out"]):
            raise RuntimeError(f"Cycles wrote no {r['out']}")
        print("MI_CLAYGS_RENDERED", r["out"], flush=True)


if __name__ == "__main__":
    try:
        main()
    except SystemExit:
        raise
    except BaseException as err:  # one line for the caller; the traceback on stderr
        traceback.print_exc()
        print("MI_CLAYGS_ERROR", f"{type(err).__name__}: {err}".replace("\n", " "), flush=True)
        sys.exit(3)
