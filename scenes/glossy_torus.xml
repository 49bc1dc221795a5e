<?xml version="1.0" encoding="utf-8"?>
<!-- A glossy red plastic torus of 6000 surfels (metallic 0, roughness 0.08) under a studio
     environment, shaded by the reflective branch (claygs) with traced visibility and its
     AOVs. Two sensors: "front" (the first, rendered by default) and "top".
     mi-claygs-render scenes/glossy_torus.xml -D res=256 -o out/glossy_torus
     The surfels and the map are made by mi_claygs.resources.write_example_assets(). -->
<scene version="3.0.0">
    <default name="res" value="128"/>
    <default name="spp" value="4"/>

    <integrator type="claygs" id="integrator">
        <string name="aovs" value="specular,diffuse,visibility,normal,alpha"/>
        <string name="visibility" value="surfels"/>
        <string name="indirect" value="sh"/>
    </integrator>

    <shape type="surfels" id="surfels">
        <string name="filename" value="surfels/glossy_torus.ply"/>
    </shape>

    <emitter type="envmap" id="env">
        <string name="filename" value="envs/studio.hdr"/>
        <transform name="to_world">
            <rotate x="1" angle="90"/>
            <rotate z="1" angle="90"/>
        </transform>
    </emitter>

    <sensor type="perspective" id="front">
        <float name="fov" value="35"/>
        <transform name="to_world">
            <lookat origin="0, -3.2, 2.0" target="0, 0, 0" up="0, 0, 1"/>
        </transform>
        <sampler type="independent" id="front_sampler">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm" id="front_film">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <string name="pixel_format" value="rgb"/>
            <rfilter type="box"/>
        </film>
    </sensor>

    <sensor type="perspective" id="top">
        <float name="fov" value="35"/>
        <transform name="to_world">
            <lookat origin="0, -0.5, 3.8" target="0, 0, 0" up="0, 0, 1"/>
        </transform>
        <sampler type="independent" id="top_sampler">
            <integer name="sample_count" value="$spp"/>
        </sampler>
        <film type="hdrfilm" id="top_film">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <string name="pixel_format" value="rgb"/>
            <rfilter type="box"/>
        </film>
    </sensor>
</scene>
