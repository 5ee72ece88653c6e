"""Add Denoise Compositing: the compositor tree Render Layers -> Denoise (Open Image Denoise,
guided by the Denoising Albedo and Denoising Normal passes) -> the compositor's output.
Add Cycles Mesh Compositing: a Cycles render of the scene's meshes (a linked scene) behind
this engine's render of the particles, which holds the meshes out, by Alpha Over.

Blender's compositor APIs differ: 4.x keeps the tree in scene.node_tree (scene.use_nodes) and
ends it in a Composite node; 5.0-5.2 keep a compositing node group in
scene.compositing_node_group, ended by a Group Output; 5.3 holds that group in the scene's
compositor effects (scene.compositing_node_group still works there, deprecated)."""
import bpy

from ..render_passes import DENOISING_ALBEDO, DENOISING_NORMAL
from ..scene_data import ENGINE_ID
from ..scene_data.cycles_meshes import CYCLES_LAYERS_NODE, cycles_mesh_scene, drawn_by_cycles_as_particles

RENDER_LAYERS_NODE = "SPH Render Layers"
DENOISE_NODE = "SPH Denoise"
ALPHA_OVER_NODE = "SPH Particles Over Meshes"
NODE_GROUPS = bpy.app.version >= (5, 0, 0)


def compositing_tree(scene):
    """The scene's compositor node tree, made if it has none."""
    if hasattr(scene, "compositor_effects"):                    # 5.3+
        effects = scene.compositor_effects
        effect = effects.active or effects.new(name="Compositing")
        if effect.node_group is None:
            effect.node_group = bpy.data.node_groups.new("Compositing", "CompositorNodeTree")
        return effect.node_group
    if hasattr(scene, "compositing_node_group"):                # 5.0-5.2
        if scene.compositing_node_group is None:
            scene.compositing_node_group = bpy.data.node_groups.new("Compositing", "CompositorNodeTree")
        return scene.compositing_node_group
    scene.use_nodes = True                                      # 4.x
    return scene.node_tree


def _node(tree, name, bl_idname, location):
    node = tree.nodes.get(name)
    if node is None or node.bl_idname != bl_idname:
        node = tree.nodes.new(bl_idname)
        node.name = node.label = name
    node.location = location
    return node


def _output_socket(tree):
    """The input that makes the composited image: the Group Output's Image (5.x) or the
    Composite node's (4.x), made where the tree has none."""
    if NODE_GROUPS:
        if not any(getattr(item, "in_out", None) == "OUTPUT" for item in tree.interface.items_tree):
            tree.interface.new_socket("Image", in_out="OUTPUT", socket_type="NodeSocketColor")
        node = next((n for n in tree.nodes if n.bl_idname == "NodeGroupOutput"), None)
        node = node or tree.nodes.new("NodeGroupOutput")
    else:
        node = next((n for n in tree.nodes if n.bl_idname == "CompositorNodeComposite"), None)
        node = node or tree.nodes.new("CompositorNodeComposite")
    node.location = (600, 0)
    return node.inputs[0]


def _use_hdr(denoise):
    """Keep scene-linear values above 1 (an input socket; on 4.x a property as well)."""
    hdr = denoise.inputs.get("HDR")
    if hdr is not None:
        hdr.default_value = True
    if hasattr(denoise, "use_hdr"):
        denoise.use_hdr = True


def add_denoise_compositing(scene, view_layer):
    """Turn on the view layer's Denoising Data passes and compositing, and wire Render Layers
    -> Denoise (image, albedo, normal) -> output. Reuses the nodes it made before, keeps the
    tree's other nodes; with Add Cycles Mesh Compositing's Alpha Over there, the denoised
    particles go over the meshes. Returns the tree; a RuntimeError (nothing changed) for
    another render engine."""
    if scene.render.engine != ENGINE_ID:
        raise RuntimeError(f"the render engine is {scene.render.engine}: choose SPH Stochastic first "
                           "(its Denoising Data passes feed the Denoise node)")
    view_layer.sph.denoising_store_passes = True
    view_layer.update_render_passes()
    scene.render.use_compositing = True
    tree = compositing_tree(scene)
    layers = _node(tree, RENDER_LAYERS_NODE, "CompositorNodeRLayers", (0, 0))
    layers.scene = scene
    layers.layer = view_layer.name
    denoise = _node(tree, DENOISE_NODE, "CompositorNodeDenoise", (300, 0))
    _use_hdr(denoise)
    missing = [name for name in ("Image", DENOISING_ALBEDO, DENOISING_NORMAL) if name not in layers.outputs]
    if missing:
        raise RuntimeError(f"the Render Layers node has no {', '.join(missing)} output; "
                           "is the render engine SPH Stochastic?")
    links = tree.links
    links.new(layers.outputs["Image"], denoise.inputs["Image"])
    links.new(layers.outputs[DENOISING_ALBEDO], denoise.inputs["Albedo"])
    links.new(layers.outputs[DENOISING_NORMAL], denoise.inputs["Normal"])
    over = tree.nodes.get(ALPHA_OVER_NODE)
    links.new(denoise.outputs["Image"], _foreground(over) if over is not None else _output_socket(tree))
    return tree


def _foreground(over):
    return over.inputs.get("Foreground") or over.inputs[2]          # 5.x names them, 4.x not


class _CompositorSetUp:
    """An operator that builds a compositor set-up for the scene's view layer: ``set_up``
    returns what it built (reported), a RuntimeError the reason it could not."""
    bl_options = {"REGISTER", "UNDO"}

    @classmethod
    def poll(cls, context):
        return context.scene is not None and context.view_layer is not None

    def execute(self, context):
        try:
            message = self.set_up(context)
        except RuntimeError as exc:
            self.report({"ERROR"}, str(exc))
            return {"CANCELLED"}
        self.report({"INFO"}, message)
        return {"FINISHED"}


class SPH_OT_add_denoise_compositing(_CompositorSetUp, bpy.types.Operator):
    """Denoise the render in the compositor: Render Layers -> Denoise (with the Denoising Albedo
    and Denoising Normal passes, turned on here) -> output"""
    bl_idname = "sph.add_denoise_compositing"
    bl_label = "Add Denoise Compositing"

    def set_up(self, context):
        add_denoise_compositing(context.scene, context.view_layer)
        return f"Compositor: Render Layers -> Denoise -> output for view layer '{context.view_layer.name}'"




def add_cycles_mesh_compositing(scene, view_layer):
    """Meshes by Cycles, particles by this engine: ``scene`` holds every mesh out
    (scene.sph.use_mesh_holdout) and renders with Film Transparent, so its image is the
    premultiplied volume in front of the meshes, alpha 0 where none; the compositor puts it
    over the Cycles scene's render (cycles_mesh_scene) with Alpha Over: volume + (1 - alpha) x
    Cycles. The particles stay invisible to Cycles: a particle mesh has no faces (a point
    cloud would render there, and it is the same object in both scenes: refused).
    Returns (tree, Cycles scene)."""
    clouds = [o.name for o in scene.objects if drawn_by_cycles_as_particles(o)]
    if clouds:
        raise RuntimeError(f"point-cloud particle objects ({', '.join(clouds)}) would render in Cycles too; "
                           "use mesh particle objects")
    other = cycles_mesh_scene(scene)
    scene.sph.use_mesh_holdout = True
    scene.render.film_transparent = True
    scene.render.use_compositing = True
    tree = compositing_tree(scene)
    particles = _node(tree, RENDER_LAYERS_NODE, "CompositorNodeRLayers", (0, 200))
    particles.scene, particles.layer = scene, view_layer.name
    meshes = _node(tree, CYCLES_LAYERS_NODE, "CompositorNodeRLayers", (0, -200))
    meshes.scene, meshes.layer = other, other.view_layers[0].name
    over = _node(tree, ALPHA_OVER_NODE, "CompositorNodeAlphaOver", (300, 0))
    background = over.inputs.get("Background") or over.inputs[1]      # 5.x names them, 4.x not
    links = tree.links
    links.new(meshes.outputs["Image"], background)
    # the particles' denoised image where Add Denoise Compositing made one
    denoise = tree.nodes.get(DENOISE_NODE)
    links.new((denoise or particles).outputs["Image"], _foreground(over))
    links.new(over.outputs["Image"], _output_socket(tree))
    return tree, other


class SPH_OT_add_cycles_mesh_compositing(_CompositorSetUp, bpy.types.Operator):
    """Render the meshes with Cycles and the particles with this engine, composited: a linked
    Cycles scene renders the meshes; this scene holds them out and goes over it (Alpha Over)"""
    bl_idname = "sph.add_cycles_mesh_compositing"
    bl_label = "Add Cycles Mesh Compositing"

    def set_up(self, context):
        _, other = add_cycles_mesh_compositing(context.scene, context.view_layer)
        return (f"Compositor: this scene's particles over scene '{other.name}' (Cycles, the meshes); "
                "the meshes are held out here")


CLASSES = (SPH_OT_add_denoise_compositing, SPH_OT_add_cycles_mesh_compositing)
