"""Blender-side tests on the `bpy` module, with the add-on installed the way Blender installs
an extension for a user: the checkout linked into `extensions/user_default` of a throw-away
BLENDER_USER_RESOURCES, a repository refresh, then `addon_utils.enable`."""
import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tools"))
import blender_session  # noqa: E402

USER_RESOURCES = blender_session.prepare_user_resources()     # before bpy is imported
import bpy  # noqa: E402

ADDON = blender_session.ADDON
# Blender 5 gives a file its own working colour space (bpy.data.colorspace); 4.x has one, the
# config's scene_linear (Linear Rec.709): the tests of other working spaces are 5.x's cases
OWN_WORKING_SPACE = hasattr(bpy.data, "colorspace")
enable_addon = blender_session.enable_extension


@pytest.fixture(scope="session")
def addon():
    module = enable_addon()
    yield module
    shutil.rmtree(USER_RESOURCES, ignore_errors=True)


@pytest.fixture
def scene(addon):
    """An empty scene rendered by our engine, small and fast."""
    bpy.ops.wm.read_homefile(use_empty=True)
    if ADDON not in bpy.context.preferences.addons:      # reading the home file keeps add-ons
        enable_addon()
    sc = bpy.context.scene
    sc.render.engine = "SPH_STOCHASTIC"
    sc.render.resolution_x, sc.render.resolution_y, sc.render.resolution_percentage = 64, 48, 100
    sc.sph.samples = 2
    return sc


@pytest.fixture
def tmp_image(tmp_path):
    return str(tmp_path / "render.exr")


def render_to_exr(scene, path):
    """Render the scene with write_still and read the float pixels back: (h, w, 4), row 0 bottom."""
    import numpy as np
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    return read_exr(path)


def read_exr(path):
    import numpy as np
    img = bpy.data.images.load(path)
    try:
        px = np.empty(img.size[0] * img.size[1] * 4, np.float32)
        img.pixels.foreach_get(px)
        return px.reshape(img.size[1], img.size[0], 4)
    finally:
        bpy.data.images.remove(img)


def render_multilayer_header(scene, path):
    """Render to a multilayer EXR (the pass list lives in its header) and return the header."""
    settings = scene.render.image_settings
    if hasattr(settings, "media_type"):                    # Blender 5
        settings.media_type = "MULTI_LAYER_IMAGE"
    else:
        settings.file_format = "OPEN_EXR_MULTILAYER"
    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)
    with open(path, "rb") as f:
        return f.read(4096)


def particle_block(scene, offset=(0.0, 0.0, 0.0)):
    """A 10^3 lattice of particles filling the unit cube + offset, one phase row (value 0, no
    emission or absorption, to be given its look): (object, phase row)."""
    import numpy as np
    g = (np.arange(10) + 0.5) / 10
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3) + offset
    mesh = bpy.data.meshes.new("block")
    mesh.from_pydata(pos.tolist(), [], [])
    obj = bpy.data.objects.new("block", mesh)
    scene.collection.objects.link(obj)
    s = obj.sph
    s.is_particles, s.phase_attribute, s.support_radius, s.density_scale = True, "", 0.25, 1e-3
    m = s.phases.add()
    m.value, m.emission, m.absorption = 0, 0.0, 0.0
    return obj, m


def geometry_node_tree(name):
    """A new Geometry Nodes tree of one geometry input and output: (tree, group input node,
    group output node), for the caller to link and give to a modifier."""
    tree = bpy.data.node_groups.new(name, "GeometryNodeTree")
    tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    return tree, tree.nodes.new("NodeGroupInput"), tree.nodes.new("NodeGroupOutput")


def add_camera(scene, location=(0.5, -2.2, 0.5)):
    """A camera at ``location`` looking along +Y (at the unit cube's front), made active."""
    import math
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    cam.location = location
    cam.rotation_euler = (math.pi / 2, 0, 0)
    scene.collection.objects.link(cam)
    scene.camera = cam
    return cam


@pytest.fixture(scope="session")
def slurm_cluster(tmp_path_factory):
    """A one-node SLURM cluster on localhost (tools/slurm_cluster.py), SLURM_CONF set for the
    clients; stopped at the end of the session, also when a test failed. No SLURM or no root
    fails here with what to install: bash tools/test.sh installs it."""
    import os
    import slurm_cluster as local_slurm
    problem = local_slurm.requirements_problem()
    if problem:
        pytest.fail(f"the SLURM tests start a local cluster: {problem} (bash tools/test.sh does this)")
    cluster = local_slurm.LocalCluster(tmp_path_factory.mktemp("slurm"))
    saved = os.environ.get("SLURM_CONF")
    cluster.start()
    os.environ.update(cluster.env())
    try:
        yield cluster
    finally:
        cluster.stop()
        if saved is None:
            os.environ.pop("SLURM_CONF", None)
        else:
            os.environ["SLURM_CONF"] = saved


def read_exr_passes(path):
    """Every layer.pass of a (multi-part or single-part) multilayer EXR, read with the OpenEXR
    package (Blender 5 writes one part per pass, 4.5 one part): {"ViewLayer.Depth": (h, w) or
    (h, w, channels) float32, row 0 at the bottom}. Per-axis channels (".X", ".Y", ".Z") are
    stacked in that order."""
    import numpy as np
    import OpenEXR
    found, axes = {}, {}
    for part in OpenEXR.File(path, separate_channels=False).parts:
        for name, channel in part.channels.items():
            pixels = np.asarray(channel.pixels, np.float32)[::-1]
            head, _, tail = name.rpartition(".")
            if tail in ("X", "Y", "Z", "W") and head:
                axes.setdefault(head, {})[tail] = pixels
            else:
                found[name] = pixels
    for head, parts in axes.items():
        order = [a for a in ("X", "Y", "Z", "W") if a in parts]
        found[head] = parts[order[0]] if len(order) == 1 else np.stack([parts[a] for a in order], -1)
    return found


def render_cancelling(scene, path, monkeypatch, polls: int | None = None, tiles: int | None = None):
    """Render (write_still) with Esc pressed (render_engine.request_cancel, as a script's
    watchdog does) at the engine's cancel poll number ``polls`` (from 0) or at the first poll
    after ``tiles`` tiles, whatever the time. Returns what happened, in order: ("poll",
    answer), ("tile",) and ("launch", kernel name), and the engine's last_render_stats."""
    engine = sys.modules[ADDON].render_engine
    final = sys.modules[f"{ADDON}.render_engine.final"]
    renderer = sys.modules[f"{ADDON}.kernels.renderer"]
    log = []
    count = lambda kind: sum(e[0] == kind for e in log)
    polled = final.FinalRender.cancelled

    def cancelled(self):
        if (polls is not None and count("poll") >= polls) or (tiles is not None and count("tile") >= tiles):
            engine.request_cancel()
        log.append(("poll", polled(self)))
        return log[-1][1]
    monkeypatch.setattr(final.FinalRender, "cancelled", cancelled)
    tile_launch = renderer.ProgressiveRender._launch

    def tile(job, region):
        log.append(("tile",))
        return tile_launch(job, region)
    monkeypatch.setattr(renderer.ProgressiveRender, "_launch", tile)
    for name in ("grid", "cache", "renderer"):
        module = sys.modules[f"{ADDON}.kernels.{name}"]

        def launch(kernel, queue, global_size, local_size, /, _launch=module.launch, **values):
            log.append(("launch", kernel.function_name))
            return _launch(kernel, queue, global_size, local_size, **values)
        monkeypatch.setattr(module, "launch", launch)
    render_to_exr(scene, path)
    return log, engine.last_render_stats


def after_cancel(log):
    """The tiles and launches after the first poll that said cancel."""
    yes = log.index(("poll", True))
    return [e for e in log[yes + 1:] if e[0] != "poll"]


def tiles_between_polls(log):
    """The most tiles launched between two polls."""
    most = run = 0
    for e in log:
        run = 0 if e[0] == "poll" else run + (e[0] == "tile")
        most = max(most, run)
    return most
