<?xml version="1.0" encoding="utf-8"?>
<!-- Clay, alpha, depth and normal AOVs of 20k surfels initialised on a unit sphere.
     python -m mi_claygs.render scenes/clay_sphere.xml -o out/clay_sphere -->
<scene version="3.0.0">
    <integrator type="claygs_clay">
        <string name="aovs" value="alpha,depth,median_depth,normal,distortion"/>
    </integrator>

    <shape type="surfels" id="surfels">
        <string name="mesh_filename" value="meshes/sphere.ply"/>
        <integer name="count" value="20000"/>
        <float name="kappa" value="3"/>
    </shape>

    <sensor type="perspective">
        <float name="fov" value="35"/>
        <transform name="to_world">
            <lookat origin="0, -4, 1.5" target="0, 0, 0" up="0, 0, 1"/>
        </transform>
        <sampler type="independent">
            <integer name="sample_count" value="1"/>
        </sampler>
        <film type="hdrfilm">
            <integer name="width" value="128"/>
            <integer name="height" value="128"/>
            <string name="pixel_format" value="rgb"/>
            <rfilter type="box"/>
        </film>
    </sensor>
</scene>
