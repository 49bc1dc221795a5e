<?xml version="1.0" encoding="utf-8"?>
<!-- A gold sphere of 6000 surfels (metallic 1, roughness 0.15) under a studio environment,
     shaded by the reflective branch (claygs) with its specular, diffuse and normal AOVs.
     mi-claygs-render scenes/metal_sphere.xml -D res=256 -o out/metal_sphere
     The surfels and the map are made by mi_claygs.resources.write_example_assets(). -->
<scene version="3.0.0">
    <default name="res" value="128"/>
    <default name="spp" value="4"/>

    <integrator type="claygs" id="integrator">
        <string name="aovs" value="specular,diffuse,normal,alpha"/>
    </integrator>

    <shape type="surfels" id="surfels">
        <string name="filename" value="surfels/metal_sphere.ply"/>
    </shape>

    <emitter type="envmap" id="env">
        <string name="filename" value="envs/studio.hdr"/>
        <!-- Z up: the map's +Y (its top row) to the world's +Z, as mi_claygs.synth orients it -->
        <transform name="to_world">
            <rotate x="1" angle="90"/>
            <rotate z="1" angle="90"/>
        </transform>
    </emitter>

    <sensor type="perspective" id="front">
        <float name="fov" value="30"/>
        <transform name="to_world">
            <lookat origin="0, -4.5, 1.6" target="0, 0, 0" up="0, 0, 1"/>
        </transform>
        <sampler type="independent" id="sampler">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm" id="film">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <string name="pixel_format" value="rgb"/>
            <rfilter type="box"/>
        </film>
    </sensor>
</scene>
