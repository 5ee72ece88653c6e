"""The Blender-side API: what the operators, panels, handlers, the render farm and the render
engine call to read and change the add-on's data in a .blend.

* ``particle_object``: particle data -> a Blender mesh (create, write a frame);
* ``mesh_object``: a solver's boundary and rigid-body meshes -> Blender mesh objects;
* ``series``: the files a particle object is bound to, and which one a scene frame shows;
* ``phases``: phase rows and what the phase attribute holds (read on data change, stored for
  the panels);
* ``attributes``: the point attributes the transfer function offers and reads;
* ``looks``: phase presets and the importer's default looks;
* ``preferences``: the add-on preferences as the renders and readers use them (the device
  list, the import memory budget);
* ``app_handlers``: installing application handlers once.

Layering (tests/test_layering.py): this package sits on ``kernels`` and ``readers``; it reads
and writes the settings through Blender's data (``obj.sph``), never by importing
``properties``, whose callbacks call it; it imports no operator, panel or render-engine
module, and those call it.
"""
#: the render engine's id: its ``bl_idname`` and the value of ``scene.render.engine`` that
#: selects it (the engine, the operators setting up a scene, the farm and the panels)
ENGINE_ID = "SPH_STOCHASTIC"

from . import attributes, looks, mesh_object, particle_object, phases, preferences, series  # noqa: E402,F401 (the API)


def register():
    phases.register()


def unregister():
    phases.unregister()
