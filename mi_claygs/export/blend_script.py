"""Run inside Blender's Python (``blender -b --python blend_script.py -- JOB`` or a Python with
``bpy``): imports the exported ``asset.glb``, lights it with the learned environment and saves
``asset.blend``. Imports nothing of mi_claygs. JOB is a JSON file::

    {"glb": ".../asset.glb", "env": ".../env.exr", "rotation_euler": [x, y, z],
     "blend": ".../asset.blend"}

Prints ``MI_CLAYGS_ERROR <message>`` and exits 1 on failure.
"""

import json
import sys


def _args():
    argv = sys.argv
    return argv[argv.index("--") + 1:] if "--" in argv else argv[1:]


def _world(bpy, env_path, euler):
    world = bpy.data.worlds.new("learned_environment")
    bpy.context.scene.world = world
    world.use_nodes = True
    nodes, links = world.node_tree.nodes, world.node_tree.links
    for n in list(nodes):
        nodes.remove(n)
    bg = nodes.new("ShaderNodeBackground")
    out = nodes.new("ShaderNodeOutputWorld")
    tex = nodes.new("ShaderNodeTexEnvironment")
    tex.image = bpy.data.images.load(env_path)
    tex.image.pack()
    for space in ("Linear Rec.709", "Linear"):
        try:
            tex.image.colorspace_settings.name = space
            break
        except TypeError:
            continue
    coord = nodes.new("ShaderNodeTexCoord")
    mapping = nodes.new("ShaderNodeMapping")
    mapping.inputs["Rotation"].default_value = tuple(euler)
    links.new(coord.outputs["Generated"], mapping.inputs["Vector"])
    links.new(mapping.outputs["Vector"], tex.inputs["Vector"])
    links.new(tex.outputs["Color"], bg.inputs["Color"])
    links.new(bg.outputs["Background"], out.inputs["Surface"])


def main():
    try:
        import bpy

        job = json.loads(open(_args()[0]).read())
        bpy.ops.wm.read_factory_settings(use_empty=True)
        bpy.ops.import_scene.gltf(filepath=job["glb"])
        for image in bpy.data.images:
            if image.packed_file is None and image.source == "FILE":
                image.pack()
        _world(bpy, job["env"], job["rotation_euler"])
        bpy.context.scene.render.engine = "CYCLES"
        bpy.ops.wm.save_as_mainfile(filepath=job["blend"], compress=True)
        print("MI_CLAYGS_RENDERED", job["blend"], flush=True)
    except Exception as e:  # reported to the caller on one line
        print("MI_CLAYGS_ERROR", f"{type(e).__name__}: {e}".replace("\n", " "), flush=True)
        sys.exit(1)


if __name__ == "__main__":
    main()
