"""Blender scene -> the renderer's triangle meshes: every mesh object of the evaluated
depsgraph that is not marked as SPH particles (modifiers applied, instances with their own
transforms, hidden-from-render and camera-invisible objects left out), flattened into one
world-space MeshSet with one material slot per (material, holdout) pair. One foreach_get
per array per mesh, never a Python loop over triangles; an instanced mesh is read once and
transformed per instance."""
from __future__ import annotations

import numpy as np

import time

from ..kernels.mesh import MeshAccelerator, MeshMaterial, SceneMeshes, empty_mesh_set, make_mesh_set, merge
from .scene_export import is_sph_object

# the lambert shading the renderer has: a Principled BSDF's other lobes are left out (said once)
IGNORED_PRINCIPLED = (("Metallic", 0.0), ("Transmission Weight", 0.0), ("Coat Weight", 0.0),
                      ("Subsurface Weight", 0.0), ("Sheen Weight", 0.0))


def _socket_value(node, name: str, warnings: list, what: str):
    """An input's own value; a linked input (a texture) is read as its value, with a warning."""
    socket = node.inputs.get(name)
    if socket is None:
        return None
    if socket.is_linked:
        warnings.append(f"{what}: '{name}' is linked to other nodes; its own value is used "
                        "(textures are not supported on meshes)")
    value = socket.default_value
    return tuple(value) if hasattr(value, "__len__") else float(value)


def _surface_node(material):
    """The node linked to the active Material Output's Surface, or None (no nodes)."""
    import bpy
    tree = getattr(material, "node_tree", None)
    # Blender 5 always shades with the nodes; 4.x only with Use Nodes on
    if tree is None or (bpy.app.version < (5, 0, 0) and not material.use_nodes):
        return None
    outputs = [n for n in tree.nodes if n.type == "OUTPUT_MATERIAL"]
    active = [n for n in outputs if n.is_active_output and n.target in ("ALL", "CYCLES")] or outputs
    if not active:
        return None
    links = active[0].inputs["Surface"].links
    return links[0].from_node if links else None


def mesh_material(material, obj, holdout: bool, warnings: list) -> MeshMaterial:
    """The renderer's material of a slot: the Principled BSDF's Base Color, Alpha and Emission
    (Color x Strength), a Diffuse BSDF's Color, an Emission shader, a Holdout shader; without
    a material the object colour; otherwise the material's viewport colour, with a warning."""
    if holdout:
        return MeshMaterial(holdout=True)
    if material is None:
        return MeshMaterial(albedo=tuple(obj.color[:3]), alpha=float(obj.color[3]))
    what = f"material '{material.name}'"
    node = _surface_node(material)
    if node is None:
        return MeshMaterial(albedo=tuple(material.diffuse_color[:3]))
    if node.type == "BSDF_PRINCIPLED":
        strength = _socket_value(node, "Emission Strength", warnings, what) or 0.0
        colour = _socket_value(node, "Emission Color", warnings, what) or (0.0, 0.0, 0.0)
        for name, off in IGNORED_PRINCIPLED:
            value = _socket_value(node, name, [], what)
            if value is not None and value != off:
                warnings.append(f"{what}: Principled '{name}' {value:g} is ignored (meshes are shaded "
                                "Lambertian: Base Color, Alpha, Emission)")
        return MeshMaterial(albedo=_socket_value(node, "Base Color", warnings, what)[:3],
                            alpha=_socket_value(node, "Alpha", warnings, what),
                            emission=tuple(strength * c for c in colour[:3]))
    if node.type == "BSDF_DIFFUSE":
        return MeshMaterial(albedo=_socket_value(node, "Color", warnings, what)[:3])
    if node.type == "EMISSION":
        strength = _socket_value(node, "Strength", warnings, what)
        colour = _socket_value(node, "Color", warnings, what)
        return MeshMaterial(albedo=(0.0, 0.0, 0.0), emission=tuple(strength * c for c in colour[:3]))
    if node.type == "HOLDOUT":
        return MeshMaterial(holdout=True)
    warnings.append(f"{what}: a {node.bl_label} shader is not supported on meshes; its viewport "
                    "colour is used (Principled BSDF, Diffuse BSDF, Emission and Holdout are)")
    return MeshMaterial(albedo=tuple(material.diffuse_color[:3]))


def holdout_objects(view_layer) -> set:
    """Names of the objects in collections set to Holdout in the view layer."""
    names, stack = set(), [view_layer.layer_collection]
    while stack:
        lc = stack.pop()
        if lc.holdout:
            names |= {o.name for o in lc.collection.all_objects}
        else:
            stack.extend(lc.children)
    return names


def _local_arrays(mesh):
    """(corner positions (L, 3), corner normals (L, 3), triangles (T, 3) into the corners,
    material index (T,), smooth (T,)) of an evaluated mesh, in its object's space. A vertex per
    corner: a corner normal is what Blender shades with (smooth, flat and sharp edges alike)."""
    mesh.calc_loop_triangles()
    n_v, n_l, n_t = len(mesh.vertices), len(mesh.loops), len(mesh.loop_triangles)
    pos = np.empty(3 * n_v, np.float32)
    mesh.vertices.foreach_get("co", pos)
    corner_vert = np.empty(n_l, np.int32)
    mesh.loops.foreach_get("vertex_index", corner_vert)
    normals = np.empty(3 * n_l, np.float32)
    mesh.corner_normals.foreach_get("vector", normals)
    tris = np.empty(3 * n_t, np.int32)
    mesh.loop_triangles.foreach_get("loops", tris)
    mat = np.empty(n_t, np.int32)
    mesh.loop_triangles.foreach_get("material_index", mat)
    smooth = np.empty(n_t, bool)
    mesh.loop_triangles.foreach_get("use_smooth", smooth)
    return pos.reshape(-1, 3)[corner_vert], normals.reshape(-1, 3), tris.reshape(-1, 3), mat, smooth


def mesh_instances(depsgraph):
    """(evaluated object, world matrix (4, 4)) of every mesh instance the render shows that is
    not SPH particles."""
    out = []
    for inst in depsgraph.object_instances:
        obj = inst.object
        if obj.type != "MESH" or is_sph_object(obj) or not inst.show_self:
            continue
        if not inst.is_instance and getattr(obj.original, "hide_render", False):
            continue
        if not getattr(obj, "visible_camera", True):
            continue
        out.append((obj, np.array(inst.matrix_world, np.float64)))
    return out


def export_meshes(depsgraph):
    """(MeshSet in world space, [MeshMaterial] per slot, warnings) of the scene's meshes."""
    warnings, parts, slots, slot_of = [], [], [], {}
    held_out = holdout_objects(depsgraph.view_layer)
    all_held_out = bool(getattr(getattr(depsgraph.scene, "sph", None), "use_mesh_holdout", False))
    cache = {}
    for obj, m in mesh_instances(depsgraph):
        mesh = obj.data
        key = mesh.as_pointer()
        if key not in cache:
            cache[key] = _local_arrays(mesh)
        pos, normals, tris, mat_index, smooth = cache[key]
        if not len(tris):
            continue
        holdout = (all_held_out or bool(getattr(obj, "is_holdout", False)) or obj.name in held_out
                   or obj.original.name in held_out)
        materials = [s.material for s in obj.material_slots] or list(mesh.materials) or [None]
        local_slots = []
        for material in materials:
            k = (material.name if material is not None else f"object:{obj.name}", holdout)
            if k not in slot_of:
                slot_of[k] = len(slots)
                slots.append(mesh_material(material, obj, holdout, warnings))
            local_slots.append(slot_of[k])
        world = pos @ m[:3, :3].T.astype(np.float32) + m[:3, 3].astype(np.float32)
        inverse_t = np.linalg.inv(m[:3, :3]).T
        n_world = (normals @ inverse_t.T).astype(np.float32)
        # a mirroring transform turns the winding: turned back, the corner normals stay on the
        # side of the triangles' front
        t = tris[:, [0, 2, 1]] if np.linalg.det(m[:3, :3]) < 0 else tris
        parts.append(make_mesh_set(world, t, np.asarray(local_slots, np.int32)[np.clip(mat_index, 0, len(local_slots) - 1)],
                                   n_world, smooth))
    seen = set()
    warnings = [w for w in warnings if not (w in seen or seen.add(w))]
    return (merge(parts) if parts else empty_mesh_set()), slots, warnings


def device_meshes(depsgraph, accelerators: dict, renderer):
    """(SceneMeshes or None without any triangle, warnings, stats) of the scene's meshes on
    ``renderer``'s device: the BVH of ``accelerators[id(renderer)]`` (a MeshAccelerator made
    there when missing), rebuilt only when the meshes changed since its last one."""
    t0 = time.perf_counter()
    mesh_set, materials, warnings = export_meshes(depsgraph)
    t1 = time.perf_counter()
    stats = {"mesh_triangles": len(mesh_set), "mesh_export_s": t1 - t0, "mesh_build_s": 0.0, "mesh_rebuilt": False}
    if not len(mesh_set):
        return None, warnings, stats
    accelerator = accelerators.get(id(renderer))
    if accelerator is None or accelerator.device is not renderer.device:
        accelerator = accelerators[id(renderer)] = MeshAccelerator(renderer.device)
    builds = accelerator.builds
    device_mesh = accelerator.update(mesh_set)
    stats.update(mesh_build_s=time.perf_counter() - t1, mesh_rebuilt=accelerator.builds > builds)
    return SceneMeshes(device_mesh, materials), warnings, stats
