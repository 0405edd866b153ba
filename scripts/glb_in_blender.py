"""Import a gs2m GLB with Blender's own glTF importer and print what it built: the mesh, its UVs and
which Principled BSDF inputs the textures drive. Not a test (bpy is a 374 MB wheel that needs
numpy < 2): run it in a venv of its own.

    python3 -m venv /tmp/bpy && /tmp/bpy/bin/pip install bpy==5.0.1
    /tmp/bpy/bin/python scripts/glb_in_blender.py sample_mesh.glb
"""

from __future__ import annotations

import sys

import bpy  # type: ignore[import-not-found]


def main(path: str) -> None:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    result = bpy.ops.import_scene.gltf(filepath=path)
    meshes = [o for o in bpy.context.scene.objects if o.type == "MESH"]
    print(f"import {result}, {len(meshes)} mesh object(s)")
    for obj in meshes:
        data = obj.data
        print(f"  {len(data.polygons):,} faces, {len(data.uv_layers)} UV layer(s), up axis +Z after Blender's "
              f"Y-up conversion, bounds {[tuple(round(c, 3) for c in v) for v in (obj.bound_box[0], obj.bound_box[6])]}")
        for material in data.materials:
            bsdf = next(n for n in material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
            linked = {link.to_socket.name: link.from_node.type for link in material.node_tree.links if link.to_node == bsdf}
            sizes = [tuple(n.image.size) for n in material.node_tree.nodes if n.type == "TEX_IMAGE"]
            print(f"  material {material.name}: textured inputs {linked}, images {sizes}")


if __name__ == "__main__":
    main(sys.argv[1])
