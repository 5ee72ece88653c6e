"""Solver meshes (boundaries, containers, obstacles, rigid bodies) as Blender mesh objects.

Not SPH particles (``obj.sph.is_particles`` stays False): the renderer treats them as the
scene's other meshes. Their files are bound like a particle series' (``obj.sph_source`` with
``kind = "MESH"``; scene_data/series.py picks the file of a frame), so a moving body follows the
frames and a static body's single file holds for every frame.

* VTK legacy / VTU / VTP: ``readers.meshes`` gives vertices and triangles; a frame change writes
  them into the object's mesh (in place when the topology is the same: a rigid body moves its
  points only), relative to ``sph_source.origin`` as the particles imported with it are
  (kernels/particles.py recentring_origin).
* STL, OBJ, PLY: read by Blender's own importers (``bpy.ops.wm.stl_import`` ...) with the axes
  left as in the file (forward Y, up Z: no conversion), once per file at import; each file's mesh
  is kept in ``sph_source.files[i].mesh`` and a frame change swaps ``obj.data``.

The up-axis conversion is the object's rotation, as for the particles (operators/import_particles.py).

A SPlisHSPlasH body gets the look its scene file gives it (``solver_body_look``): a Principled
BSDF of its ``color``; a container the fluid fills (``mapInvert``) has its winding flipped so its
normals face the fluid, a material that culls back faces (the camera sees through the near walls
onto the far ones: a cutaway) and casts no shadow (its lid leaves the water lit).
"""
from __future__ import annotations

import os
from dataclasses import replace

import bpy
import numpy as np

from ..kernels.particles import ParticleDataError, float32_about, printable
from ..readers import meshes

IMPORTERS = {".stl": "stl_import", ".obj": "obj_import", ".ply": "ply_import"}

# Edges between a solver mesh's faces that meet at more than this are sharp (Blender's Shade
# Auto Smooth default): a box's faces shade flat, a tessellated cylinder smooth. Smooth
# everywhere, a container's eight shared corners gave its walls diagonal normals (a wall
# shaded as a gradient, part of a face's cosine lobe below its surface).
SMOOTH_ANGLE_DEGREES = 30.0


def _topology_equal(mesh, triangles: np.ndarray) -> bool:
    if len(mesh.polygons) != len(triangles) or len(mesh.loops) != triangles.size:
        return False
    loops = np.empty(len(mesh.loops), np.int32)
    mesh.loops.foreach_get("vertex_index", loops)
    return np.array_equal(loops, triangles.reshape(-1))


def write_mesh(mesh, data, flip: bool = False) -> bool:
    """Put ``data`` (readers.meshes.MeshData, or None: nothing) into ``mesh``, each triangle's
    winding reversed with ``flip`` (obj.sph_source.flip_winding). True when only the points were
    overwritten (same vertex count and triangles), False when the geometry was built."""
    if flip and data is not None:
        data = replace(data, triangles=np.ascontiguousarray(data.triangles[:, ::-1]))
    if data is not None and len(mesh.vertices) == len(data.vertices) and _topology_equal(mesh, data.triangles):
        mesh.vertices.foreach_set("co", np.ascontiguousarray(data.vertices, np.float32).reshape(-1))
        mesh.update()
        return True
    mesh.clear_geometry()
    if data is None or not len(data.triangles):
        mesh.update()
        return False
    n, m = len(data.vertices), len(data.triangles)
    mesh.vertices.add(n)
    mesh.vertices.foreach_set("co", np.ascontiguousarray(data.vertices, np.float32).reshape(-1))
    mesh.loops.add(3 * m)
    mesh.loops.foreach_set("vertex_index", np.ascontiguousarray(data.triangles, np.int32).reshape(-1))
    mesh.polygons.add(m)
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * m, 3, dtype=np.int32))
    # a solver's degenerate triangles (a corner twice) would make an invalid Blender mesh
    mesh.validate(clean_customdata=False)
    mesh.set_sharp_from_angle(angle=float(np.radians(SMOOTH_ANGLE_DEGREES)))
    mesh.update()
    return False


def create_mesh_object(context, data, name: str, flip: bool = False):
    """A new mesh object in the active collection holding ``data`` (MeshData; ``flip``: see
    write_mesh)."""
    mesh = bpy.data.meshes.new(name)
    try:
        write_mesh(mesh, data, flip)
        obj = bpy.data.objects.new(name, mesh)
    except Exception:
        bpy.data.meshes.remove(mesh)
        raise
    context.collection.objects.link(obj)
    return obj


def import_with_blender(context, path: str, origin=(0.0, 0.0, 0.0)):
    """The mesh object Blender's importer makes of an STL, OBJ or PLY file, file axes kept,
    its vertices relative to ``origin`` (the particles' beside it: Blender's importers read
    float32, whose detail far from zero is gone already, but the mesh lines up with them).
    Raises ParticleDataError (naming the file) when the importer fails or reads no faces; what
    it made is then removed by the caller's clean-up (operators/import_particles.py)."""
    ext = os.path.splitext(path)[1].lower()
    op = getattr(bpy.ops.wm, IMPORTERS[ext])
    before = set(bpy.data.objects)
    options = dict(filepath=path, forward_axis="Y", up_axis="Z", global_scale=1.0)
    if ext == ".obj":
        options["use_split_objects"] = False          # one object per file, as for STL and PLY
        options["use_split_groups"] = False
    try:
        result = op(**options)
    except RuntimeError as exc:                        # the importer's error report
        raise ParticleDataError(f"{printable(path)}: Blender's {ext[1:].upper()} importer failed: "
                                f"{str(exc).strip()}") from exc
    new = [o for o in bpy.data.objects if o not in before]
    objects = [o for o in new if o.type == "MESH"]
    if "FINISHED" not in result or not objects or not len(objects[0].data.polygons):
        raise ParticleDataError(f"{printable(path)}: Blender's {ext[1:].upper()} importer read no faces "
                                "(not a mesh, or a damaged file)")
    obj = objects[0]
    if obj.name not in context.collection.objects:      # the importers link to the active layer's
        for collection in list(obj.users_collection):    # collection; the particles go to this one
            collection.objects.unlink(obj)
        context.collection.objects.link(obj)
    _move_vertices(obj.data, origin)
    return obj


def _move_vertices(mesh, origin):
    """The vertices of ``mesh`` less ``origin``, in float64."""
    if not any(origin) or not len(mesh.vertices):
        return
    points = np.empty(3 * len(mesh.vertices), np.float32)
    mesh.vertices.foreach_get("co", points)
    mesh.vertices.foreach_set("co", float32_about(points.reshape(-1, 3).astype(np.float64), origin).reshape(-1))
    mesh.update()


def show_file(obj, entry, path: str | None) -> str | None:
    """Show one bound file in a mesh object (``entry``: its SPH_PG_source_file; None and path
    None: nothing). Never raises: a missing or bad file empties the mesh and the problem is
    returned."""
    if entry is not None and entry.mesh is not None:
        if obj.data != entry.mesh:
            obj.data = entry.mesh
        return None
    try:
        data = meshes.load_mesh(path, obj.sph_source.origin) if path else None
    except ParticleDataError as exc:
        write_mesh(obj.data, None)
        return str(exc)
    try:
        write_mesh(obj.data, data, obj.sph_source.flip_winding)
    except Exception as exc:  # noqa: BLE001 - a frame change must never raise
        obj.data.clear_geometry()
        return f"{printable(path)}: cannot write the mesh: {exc}"
    return None


def solver_body_look(obj, body) -> None:
    """The look of a solver body (readers.solvers.RigidBody) on its mesh object: a material of
    its own, a Principled BSDF with Base Color the body's colour (default grey) and Specular IOR
    Level 0 (a matte, Lambertian look); for a container
    (``map_invert``) Backface Culling on and the object's Shadow ray visibility off. The
    winding is flipped by the caller (``sph_source.flip_winding``, write_mesh)."""
    colour = body.color or (0.8, 0.8, 0.8, 1.0)
    mat = bpy.data.materials.new(obj.name)
    if mat.node_tree is None or (bpy.app.version < (5, 0, 0) and not mat.use_nodes):
        mat.use_nodes = True
    node = next(n for n in mat.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
    node.inputs["Base Color"].default_value = colour
    node.inputs["Alpha"].default_value = colour[3]
    node.inputs["Specular IOR Level"].default_value = 0.0
    mat.diffuse_color = colour                        # the Solid viewport's colour
    mat.use_backface_culling = body.map_invert
    obj.data.materials.clear()
    obj.data.materials.append(mat)
    if body.map_invert:
        obj.visible_shadow = False
