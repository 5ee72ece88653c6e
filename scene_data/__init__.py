"""The Blender-side API: what the operators, panels, handlers, the render farm and the render
engine call to read and change the add-on's data in a .blend.

* ``particle_object``: particle data -> a Blender mesh (create, write a frame);
* ``mesh_object``: a solver's boundary and rigid-body meshes -> Blender mesh objects;
* ``series``: the files a particle object is bound to, and which one a scene frame shows;
* ``phases``: phase rows and what the phase attribute holds (read on data change, stored for
  the panels);
* ``looks``: phase presets and the importer's default looks;
* ``preferences``: the add-on preferences as the renders and readers use them;
* ``app_handlers``: installing application handlers once.

Layering (tests/test_layering.py): this package sits on ``properties``, ``kernels`` and
``readers``; it imports no operator, panel or render-engine module, and those call it.
"""
from . import looks, mesh_object, particle_object, phases, preferences, series  # noqa: F401 (the API)


def register():
    phases.register()


def unregister():
    phases.unregister()
