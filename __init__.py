"""SPH Stochastic Renderer: stochastic direct volume rendering of multi-phase SPH particles
(Piochowiak, Rapp, Dachsbacher, CGF 2020) as a Blender render engine."""

# Order matters: properties before the engine and panels that use them.
from . import properties, scene_data, render_engine, operators, panels, handlers, farm

MODULES = (properties, scene_data, render_engine, operators, panels, handlers, farm)


def register():
    for module in MODULES:
        module.register()


def unregister():
    for module in reversed(MODULES):
        module.unregister()
