<?xml version="1.0" encoding="utf-8"?>
<!-- Clay, alpha, depth and normal AOVs of 20k surfels initialised on a unit sphere.
     mi-claygs-render scenes/clay_sphere.xml -D res=256 -o out/clay_sphere -->
<scene version="3.0.0">
    <default name="res" value="128"/>
    <default name="spp" value="1"/>

    <integrator type="claygs_clay" id="integrator">
        <string name="aovs" value="alpha,depth,median_depth,normal,distortion"/>
    </integrator>

    <shape type="surfels" id="surfels">
        <string name="mesh_filename" value="meshes/sphere.ply"/>
        <integer name="count" value="20000"/>
        <float name="kappa" value="3"/>
    </shape>

    <sensor type="perspective" id="front">
        <float name="fov" value="35"/>
        <transform name="to_world">
            <lookat origin="0, -4, 1.5" target="0, 0, 0" up="0, 0, 1"/>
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
