"""Blender scene -> the renderer's triangle meshes: every mesh object of the evaluated
depsgraph that is not marked as SPH particles (modifiers applied, instances with their own
transforms, hidden-from-render and camera-invisible objects left out), flattened into one
world-space MeshSet with one material slot per (material, holdout, casts shadow): a slot
carries the material's Backface Culling and the object's Shadow ray visibility. One foreach_get
per array per mesh, never a Python loop over triangles; an instanced mesh is read once and
transformed per instance."""
from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from ..kernels.device import build_program, has_program
from ..kernels.mesh import (MeshAccelerator, MeshMaterial, SceneMeshes, empty_mesh_set, make_mesh_set, merge,
                           mesh_build_defines)
from ..scene_data.render_visibility import disabled_in_renders, rendered_objects
from .scene_export import is_sph_object, ray_visibility
from .shader_nodes import cycles_output, linked_node

# the Principled BSDF's inputs the renderer does not shade, with the value at which they
# change nothing (a warning names each one set otherwise)
IGNORED_PRINCIPLED = (("Transmission Weight", 0.0), ("Coat Weight", 0.0), ("Subsurface Weight", 0.0),
                      ("Sheen Weight", 0.0), ("Anisotropic", 0.0), ("Thin Film Thickness", 0.0),
                      ("Diffuse Roughness", 0.0))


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


# a material whose nodes give Cycles no surface shader (no Cycles output, Surface unlinked,
# its link or its node muted): Cycles renders it black
NO_SURFACE = "no surface"


def _surface_node(material):
    """The node Cycles shades the surface with (the Cycles output's Surface, through reroutes),
    None without nodes (the viewport colour), NO_SURFACE where the nodes give none."""
    import bpy
    tree = getattr(material, "node_tree", None)
    # Blender 5 always shades with the nodes; 4.x only with Use Nodes on
    if tree is None or (bpy.app.version < (5, 0, 0) and not material.use_nodes):
        return None
    output = cycles_output(tree)
    node = linked_node(output.inputs["Surface"]) if output is not None else None
    return NO_SURFACE if node is None else node


def default_surface() -> MeshMaterial:
    """What Cycles renders a mesh without a material (or an empty slot) with: Blender 4's
    default surface, a diffuse grey 0.8; Blender 5's default Principled BSDF (Base Color 0.8,
    Roughness 0.5, IOR 1.5, Specular IOR Level 0.5, Multiscatter GGX), measured against it. The
    object colour, white by default, is the viewport's Solid mode's (25 % brighter)."""
    import bpy
    if bpy.app.version < (5, 0, 0):
        return MeshMaterial(albedo=(0.8, 0.8, 0.8))
    return MeshMaterial(albedo=(0.8, 0.8, 0.8), roughness=0.5, ior=1.5, specular_ior_level=0.5,
                        specular_tint=(1.0, 1.0, 1.0), multiscatter=True)


def mesh_material(material, holdout: bool, warnings: list) -> MeshMaterial:
    """The renderer's material of a slot: the Principled BSDF's Base Color, Metallic,
    Roughness, IOR, Specular IOR Level and Tint, distribution, Alpha and Emission (Color x
    Strength), a Diffuse BSDF's Color, an Emission shader, a Holdout shader; without a
    material Cycles' default surface (default_surface); otherwise the material's viewport
    colour, with a warning. ``holdout``: a hole that keeps the material's Alpha (a holdout of
    Alpha 0.3 cuts 30 % of what lies behind, as in Cycles)."""
    if holdout:
        alpha = 1.0 if material is None else mesh_material(material, False, []).alpha
        return MeshMaterial(holdout=True, alpha=alpha)
    if material is None:
        return default_surface()
    what = f"material '{material.name}'"
    node = _surface_node(material)
    if node is None:
        return MeshMaterial(albedo=tuple(material.diffuse_color[:3]))
    if node is NO_SURFACE:
        return MeshMaterial(albedo=(0.0, 0.0, 0.0))
    if node.inputs.get("Normal") is not None and node.inputs["Normal"].is_linked:
        warnings.append(f"{what}: its Normal input (a normal or bump map) is ignored: meshes shade their "
                        "own normals")
    if node.type == "BSDF_PRINCIPLED":
        strength = _socket_value(node, "Emission Strength", warnings, what) or 0.0
        colour = _socket_value(node, "Emission Color", warnings, what) or (0.0, 0.0, 0.0)
        for name, off in IGNORED_PRINCIPLED:
            value = _socket_value(node, name, [], what)
            if value is not None and value != off:
                warnings.append(f"{what}: Principled '{name}' {value:g} is ignored (meshes shade Base Color, "
                                "Metallic, Roughness, IOR, Specular IOR Level and Tint, Alpha and Emission)")
        return MeshMaterial(albedo=_socket_value(node, "Base Color", warnings, what)[:3],
                            alpha=_socket_value(node, "Alpha", warnings, what),
                            emission=tuple(strength * c for c in colour[:3]),
                            roughness=_socket_value(node, "Roughness", warnings, what),
                            metallic=_socket_value(node, "Metallic", warnings, what),
                            ior=_socket_value(node, "IOR", warnings, what),
                            specular_ior_level=_socket_value(node, "Specular IOR Level", warnings, what),
                            specular_tint=_socket_value(node, "Specular Tint", warnings, what)[:3],
                            multiscatter=node.distribution == "MULTI_GGX")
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


def _attribute(mesh, name: str, domain: str, n: int, dtype, field: str = "value"):
    """A built-in attribute's values (n,), or None where the mesh has none of that domain."""
    attr = mesh.attributes.get(name)
    if attr is None or attr.domain != domain or len(attr.data) != n:
        return None
    out = np.empty(n, dtype)
    attr.data.foreach_get(field, out)
    return out


def _local_arrays(mesh, previous=None):
    """((vertex positions (V, 3), corner vertices (L,), corner normals (L, 3), triangles (T, 3)
    into the corners, material index (T,), smooth (T,), triangle faces (T,)) of an evaluated
    mesh, in its object's space, and whether they equal ``previous`` (the same tuple of an
    earlier export). A corner normal is what Blender shades with (smooth, flat and sharp edges
    alike). Read through the built-in attributes where the mesh has them (.corner_vert,
    material_index, sharp_face: ten times faster than the loops' and loop triangles'
    properties), else the properties. The loop triangles' corners, the one slow read (0.01 s
    for 100k triangles), are not read where every face is a triangle, and are taken from
    ``previous`` where everything they follow from is equal: Blender tessellates a face from
    its corners' positions, and the face of each triangle (faces have corners - 2 triangles
    each, in order) fixes the faces' corners."""
    mesh.calc_loop_triangles()
    n_v, n_l, n_t, n_f = len(mesh.vertices), len(mesh.loops), len(mesh.loop_triangles), len(mesh.polygons)
    pos = np.empty(3 * n_v, np.float32)
    mesh.attributes["position"].data.foreach_get("vector", pos)
    corner_vert = _attribute(mesh, ".corner_vert", "CORNER", n_l, np.int32)
    if corner_vert is None:
        corner_vert = np.empty(n_l, np.int32)
        mesh.loops.foreach_get("vertex_index", corner_vert)
    normals = np.empty(3 * n_l, np.float32)
    mesh.corner_normals.foreach_get("vector", normals)
    face = np.empty(n_t, np.int32)
    mesh.loop_triangle_polygons.foreach_get("value", face)
    face_mat = _attribute(mesh, "material_index", "FACE", n_f, np.int32)
    mat = face_mat[face] if face_mat is not None else np.zeros(n_t, np.int32)
    # custom normals are what Blender and Cycles shade with, on faces flagged flat as well
    sharp = None if mesh.has_custom_normals else _attribute(mesh, "sharp_face", "FACE", n_f, bool)
    smooth = ~sharp[face] if sharp is not None else np.ones(n_t, bool)    # no attribute: all smooth
    pos, normals = pos.reshape(-1, 3), normals.reshape(-1, 3)
    # array_equal: a NaN never equals itself, so such a mesh is read again, never reused
    same = previous is not None and all(
        np.array_equal(a, b) for a, b in zip((pos, corner_vert, normals, mat, smooth, face),
                                             (previous[k] for k in (0, 1, 2, 4, 5, 6))))
    if same:
        tris = previous[3]
    elif n_t == n_f:
        # every face a triangle (a face of k corners has k - 2 triangles, at least one): its
        # one triangle is its corners in order, and the faces' corners follow one another, so
        # the corners are 0 .. L - 1 as they are (a solver's or an STL's triangle mesh)
        tris = np.arange(n_l, dtype=np.int32).reshape(-1, 3)
    else:
        tris = np.empty(3 * n_t, np.int32)
        mesh.loop_triangles.foreach_get("loops", tris)
        tris = tris.reshape(-1, 3)
    return (pos, corner_vert, normals, tris, mat, smooth, face), same


def affine(points: np.ndarray, m: np.ndarray) -> np.ndarray:
    """points (N, 3) float32 times the 3 x 3 part of m plus its translation (m may be 3 x 3),
    one output coordinate at a time from the three input columns: NumPy's matmul with an inner
    size of 3 is ten times slower, and broadcasting a column of m over the (N, 3) rows four
    times slower (6 ms against 1.5 for 200k corner normals)."""
    m = np.asarray(m, np.float32)
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    out = np.empty((len(points), 3), np.float32)
    for row in range(3):
        coordinate = x * m[row, 0]
        coordinate += y * m[row, 1]
        coordinate += z * m[row, 2]
        if m.shape[1] == 4:
            coordinate += m[row, 3]
        out[:, row] = coordinate
    return out


def mesh_instances(depsgraph):
    """(evaluated object, world matrix (4, 4), whether it is an instance of another object's)
    of every mesh instance the render shows that is not SPH particles, yielded while the
    depsgraph's iteration is at it: an instance's object is a temporary that Blender reuses
    for the next instance and frees when the iteration ends (kept in a list, geometry-nodes
    instances read another instance's mesh, and Blender crashed), so the caller reads what it
    needs of it before asking for the next."""
    rendered, known = rendered_objects(depsgraph.scene), {}
    for inst in depsgraph.object_instances:
        obj = inst.object
        if obj.type != "MESH" or is_sph_object(obj) or not inst.show_self:
            continue
        if not inst.is_instance and disabled_in_renders(obj, rendered):
            continue
        visibility = ray_visibility(inst, depsgraph.view_layer, known)
        if not visibility.seen_by_camera:        # its shadow goes with it (docs/meshes.md)
            continue
        yield obj, np.array(inst.matrix_world, np.float64), bool(inst.is_instance), visibility


@dataclass(frozen=True)
class MeshPart:
    """One instance's corners in the exported MeshSet: ``start`` to ``end``, from the object
    named ``name`` (its original), ``matrix`` its world matrix, ``corner_vertex`` each
    corner's vertex of its evaluated mesh of ``n_vertices``; ``instanced``: an instance of
    another object's (a collection instance, geometry nodes), whose own pose is not its
    object's. What motion blur moves (render_engine/final.py)."""
    name: str
    start: int
    end: int
    matrix: np.ndarray
    corner_vertex: np.ndarray
    n_vertices: int
    instanced: bool


class ExportCache:
    """What the last export read, for the next one (export_meshes): each mesh's arrays by
    (object, mesh) name, and the instances' signature with the mesh set made of them. An
    export whose meshes, transforms and slots all equal the last one's returns the same
    MeshSet object, which MeshAccelerator then knows without comparing it. Held beside the
    renderer's tree (device_meshes); it keeps a copy of the meshes' local arrays."""

    def __init__(self):
        self.meshes: dict = {}
        self.signature = None
        self.mesh_set = None
        self.parts: list = []             # MeshPart per instance of mesh_set


def export_meshes(depsgraph, cache: ExportCache | None = None):
    """(MeshSet in world space, [MeshMaterial] per slot, warnings) of the scene's meshes.
    With ``cache`` (the ExportCache of the last export, updated here), an unchanged mesh's
    triangles are not read again, and an unchanged scene returns the last MeshSet itself."""
    warnings, slots, slot_of = [], [], {}
    all_held_out = bool(getattr(getattr(depsgraph.scene, "sph", None), "use_mesh_holdout", False))
    override = getattr(depsgraph.view_layer, "material_override", None)
    arrays, unchanged, names, seen_meshes, instances, signature = {}, {}, {}, {}, [], []
    for obj, m, instanced, visibility in mesh_instances(depsgraph):
        mesh = obj.data
        key = mesh.as_pointer()
        if key not in arrays:
            name = (obj.original.name_full, mesh.name_full)
            previous = cache.meshes.get(name) if cache is not None else None
            arrays[key], unchanged[key] = _local_arrays(mesh, previous)
            names[key] = name
            seen_meshes[name] = arrays[key]
        local = arrays[key]
        if not len(local[3]):
            continue
        holdout = all_held_out or visibility.holdout
        casts_shadow = visibility.shadow          # Object › Visibility › Ray Visibility › Shadow
        materials = [s.material for s in obj.material_slots] or list(mesh.materials) or [None]
        if override is not None:                  # View Layer › Override › Material: every slot's, as Cycles
            materials = [override] * len(materials)
        local_slots = []
        for material in materials:
            k = (material.name if material is not None else None, holdout, casts_shadow)   # None: default surface
            if k not in slot_of:
                slot_of[k] = len(slots)
                # Backface Culling is the material's (Cycles ignores it; the viewport culls)
                cull = bool(getattr(material, "use_backface_culling", False))
                slots.append(replace(mesh_material(material, holdout, warnings),
                                     cull_backfaces=cull, casts_shadow=casts_shadow))
            local_slots.append(slot_of[k])
        instances.append((local, m, local_slots, (obj.original.name, instanced)))
        signature.append((names[key], m.tobytes(), tuple(local_slots)))
    seen = set()
    warnings = [w for w in warnings if not (w in seen or seen.add(w))]
    if (cache is not None and cache.mesh_set is not None and signature == cache.signature
            and all(unchanged.values())):
        return cache.mesh_set, slots, warnings
    parts, records, start = [], [], 0
    for (pos, corner_vert, normals, tris, mat_index, smooth, _), m, local_slots, (name, instanced) in instances:
        records.append(MeshPart(name, start, start + len(corner_vert), m, corner_vert, len(pos), instanced))
        start += len(corner_vert)
        identity = np.array_equal(m, np.eye(4))
        world = np.take(pos if identity else affine(pos, m), corner_vert, axis=0)   # take: a quarter of [corner_vert]
        n_world = normals if identity else affine(normals, np.linalg.inv(m[:3, :3]).T)
        # a mirroring transform turns the winding: turned back, the corner normals stay on the
        # side of the triangles' front
        t = tris[:, [0, 2, 1]] if np.linalg.det(m[:3, :3]) < 0 else tris
        parts.append(make_mesh_set(world, t, np.asarray(local_slots, np.int32)[np.clip(mat_index, 0, len(local_slots) - 1)],
                                   n_world, smooth))
    mesh_set = merge(parts) if parts else empty_mesh_set()
    if cache is not None:
        cache.meshes, cache.signature, cache.mesh_set, cache.parts = seen_meshes, signature, mesh_set, records
    return mesh_set, slots, warnings


def exported_parts(accelerators: dict, renderer) -> tuple:
    """(MeshSet, [MeshPart]) of the last export device_meshes made for ``renderer``."""
    cache = accelerators.get(("export", id(renderer)))
    return (None, []) if cache is None else (cache.mesh_set, cache.parts)


def device_meshes(depsgraph, accelerators: dict, renderer):
    """(SceneMeshes or None without any triangle, warnings, stats) of the scene's meshes on
    ``renderer``'s device: the BVH of ``accelerators[id(renderer)]`` (a MeshAccelerator made
    there when missing), rebuilt only when the meshes changed since its last one; the last
    export's ExportCache beside it (``accelerators[("export", id(renderer))]``), so that
    unchanged meshes are not read again."""
    t0 = time.perf_counter()
    cache = accelerators.setdefault(("export", id(renderer)), ExportCache())
    last = cache.mesh_set
    mesh_set, materials, warnings = export_meshes(depsgraph, cache)
    t1 = time.perf_counter()
    stats = {"mesh_triangles": len(mesh_set), "mesh_export_s": t1 - t0, "mesh_build_s": 0.0, "mesh_compile_s": 0.0,
             "mesh_program_built": False, "mesh_rebuilt": False,
             "mesh_export_reused": last is not None and mesh_set is last}
    if not len(mesh_set):
        return None, warnings, stats
    accelerator = accelerators.get(id(renderer))
    if accelerator is None or accelerator.device is not renderer.device:
        accelerator = accelerators[id(renderer)] = MeshAccelerator(renderer.device)
    builds = accelerator.builds
    # the device build's program compiles once per process (about a second on PoCL without
    # its cache): timed apart, so the build's figure is the build's
    compile_s = 0.0
    program_built = not has_program(renderer.device, "mesh_build", mesh_build_defines(renderer.device))
    if program_built:
        build_program(renderer.device, "mesh_build", mesh_build_defines(renderer.device))
        compile_s = time.perf_counter() - t1
    device_mesh = accelerator.update(mesh_set)
    stats.update(mesh_build_s=time.perf_counter() - t1 - compile_s, mesh_compile_s=compile_s,
                 mesh_program_built=program_built, mesh_rebuilt=accelerator.builds > builds)
    return SceneMeshes(device_mesh, materials), warnings, stats
