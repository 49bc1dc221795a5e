<?xml version="1.0" encoding="utf-8"?>
<!-- A non-convex example: 30k surfels on a torus, its geometry AOVs (the default scene of mi-claygs-render).
     mi-claygs-render scenes/clay_torus.xml -D res=160 -o out/clay_torus -->
<scene version="3.0.0">
    <default name="res" value="128"/>
    <integrator type="claygs_clay" id="integrator">
        <string name="aovs" value="alpha,depth,normal,albedo,roughness"/>
    </integrator>
    <shape type="surfels" id="surfels">
        <string name="mesh_filename" value="meshes/torus.ply"/>
        <integer name="count" value="30000"/>
    </shape>
    <sensor type="perspective" id="front">
        <float name="fov" value="40"/>
        <transform name="to_world">
            <lookat origin="0, -3, 2.2" target="0, 0, 0" up="0, 0, 1"/>
        </transform>
        <film type="hdrfilm" id="film">
            <integer name="width" value="$res"/>
            <integer name="height" value="$res"/>
            <string name="pixel_format" value="rgb"/>
            <rfilter type="box"/>
        </film>
    </sensor>
</scene>
