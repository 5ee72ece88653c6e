"""Phase materials inside Blender: the phase list and its operators, presets, transfer
functions (colour ramp over a point attribute), lamps, undo, save/reload, the panels' draw()
and bad input (too many phases, a missing transfer-function attribute, a float phase
attribute)."""
import math
import sys
from types import SimpleNamespace

import bpy
import numpy as np
import pytest

from conftest import ADDON, OWN_WORKING_SPACE, geometry_node_tree, read_exr, render_to_exr
from conftest import add_camera as conftest_add_camera


def addon():
    return sys.modules[ADDON]


# ---- helpers ------------------------------------------------------------------------------

def particle_object(scene, phases=(0, 1), phase_type="INT", side=14, name="P", phase_values=None):
    """A jittered lattice in the unit cube, phase by x band (one band per entry of phases);
    attributes: phase, temp (float = z), velocity (vector (x, 2y, 0))."""
    rng = np.random.default_rng(1)
    g = (np.arange(side) + 0.5) / side
    pos = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    pos += rng.uniform(-0.1, 0.1, pos.shape) / side
    n = len(pos)
    band = np.minimum((pos[:, 0] * len(phases)).astype(int), len(phases) - 1)
    values = np.asarray(phases)[band] if phase_values is None else np.asarray(phase_values)
    mesh = bpy.data.meshes.new(name)
    mesh.vertices.add(n)
    mesh.vertices.foreach_set("co", pos.astype(np.float32).reshape(-1))
    if phase_type is not None:
        attr = mesh.attributes.new("phase", phase_type, "POINT")
        attr.data.foreach_set("value", values.astype(np.int32 if phase_type == "INT" else np.float32))
    mesh.attributes.new("temp", "FLOAT", "POINT").data.foreach_set("value", pos[:, 2].astype(np.float32))
    vel = np.stack([pos[:, 0], 2 * pos[:, 1], np.zeros(n)], 1).astype(np.float32)
    mesh.attributes.new("velocity", "FLOAT_VECTOR", "POINT").data.foreach_set("vector", vel.reshape(-1))
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    scene.collection.objects.link(obj)
    s = obj.sph
    s.is_particles = True
    s.phase_attribute = "phase" if phase_type is not None else ""
    s.support_radius = 2.5 / side
    s.density_scale = (1.0 / side) ** 3
    bpy.context.view_layer.objects.active = obj
    return obj, pos, values


def add_camera(scene):
    return conftest_add_camera(scene, (0.5, -2.5, 0.5))


def export(obj=None):
    bpy.context.view_layer.update()
    return addon().render_engine.scene_export.export_particles(bpy.context.evaluated_depsgraph_get())


def ramp(tex, colours):
    """Set a colour ramp to the given RGBA stops, evenly spaced."""
    elements = tex.color_ramp.elements
    while len(elements) < len(colours):
        elements.new(0.5)
    while len(elements) > len(colours):
        elements.remove(elements[-1])
    for i, (e, c) in enumerate(zip(elements, colours)):
        e.position = i / (len(colours) - 1)
        e.color = c


def with_object(obj):
    return bpy.context.temp_override(object=obj, active_object=obj)


# ---- a layout that records draw() calls and checks them against Blender's UILayout ------

UI_RNA = bpy.types.UILayout.bl_rna
UI_FUNCTIONS = UI_RNA.functions
ICONS = set(UI_FUNCTIONS["label"].parameters["icon"].enum_items.keys())
SUB_LAYOUTS = {"row", "column", "box", "split", "column_flow", "grid_flow", "panel", "menu_pie"}


def operator_properties(idname):
    module, name = idname.split(".")
    assert hasattr(bpy.types, f"{module.upper()}_OT_{name}"), f"no operator {idname}"
    return getattr(getattr(bpy.ops, module), name).get_rna_type().properties


class OperatorProps:
    def __init__(self, idname, log):
        self.__dict__.update(idname=idname, log=log)

    def __setattr__(self, name, value):
        props = operator_properties(self.idname)
        assert name in props, f"{self.idname} has no property {name}"
        self.log.append(("operator_prop", dict(operator=self.idname, property=name, value=value)))


class RecordingLayout:
    """Stands in for bpy.types.UILayout: every call must exist in UILayout's RNA with the
    parameters used, properties must exist on their data, operators must be registered,
    icons must be valid. ``log`` keeps (function, arguments) of every call."""

    def __init__(self, log=None):
        self.__dict__["log"] = [] if log is None else log

    def __setattr__(self, name, value):
        assert name in UI_RNA.properties, f"UILayout has no attribute {name}"
        self.log.append(("set", dict(name=name, value=value)))

    def __getattr__(self, name):
        assert name in UI_FUNCTIONS, f"UILayout has no function {name}"
        params = [p for p in UI_FUNCTIONS[name].parameters if not p.is_output]
        names = [p.identifier for p in params]

        def call(*args, **kwargs):
            assert len(args) <= len(names), f"{name}: too many arguments"
            for k in kwargs:
                assert k in names, f"UILayout.{name} has no parameter {k}"
            bound = dict(zip(names, args), **kwargs)
            for p in params:
                assert not p.is_required or p.identifier in bound, f"{name}: {p.identifier} missing"
            if "icon" in bound:
                assert bound["icon"] in ICONS, f"unknown icon {bound['icon']}"
            self._check(name, bound)
            self.log.append((name, bound))
            if name in SUB_LAYOUTS:
                return RecordingLayout(self.log)
            if name == "operator":
                return OperatorProps(bound["operator"], self.log)
            return None
        return call

    @staticmethod
    def _check(name, a):
        def has(data, prop):
            assert data is not None, f"{name}: data is None"
            assert prop in data.bl_rna.properties, f"{name}: {data!r} has no property {prop}"
        if name in {"prop", "template_color_ramp", "prop_enum", "props_enum", "prop_menu_enum"}:
            has(a["data"], a["property"])
        elif name == "prop_search":
            has(a["data"], a["property"])
            has(a["search_data"], a["search_property"])
        elif name == "template_list":
            assert hasattr(bpy.types, a["listtype_name"]), f"UIList {a['listtype_name']} is not registered"
            has(a["dataptr"], a["propname"])
            has(a["active_dataptr"], a["active_propname"])
        elif name in {"operator", "operator_menu_enum"}:
            props = operator_properties(a["operator"])
            if name == "operator_menu_enum":
                assert a["property"] in props
        elif name == "label":
            assert isinstance(a.get("text", ""), str)

    def labels(self):
        return [a.get("text", "") for f, a in self.log if f == "label"]

    def calls(self, function):
        return [a for f, a in self.log if f == function]


OBJECT_PANELS = ("OBJECT_PT_sph_particles", "OBJECT_PT_sph_phases", "OBJECT_PT_sph_phase_volume",
                 "OBJECT_PT_sph_phase_surface", "OBJECT_PT_sph_phase_transfer", "OBJECT_PT_sph_source")


def panel_context(obj, scene):
    return SimpleNamespace(object=obj, active_object=obj, scene=scene, engine=scene.render.engine,
                           evaluated_depsgraph_get=bpy.context.evaluated_depsgraph_get,
                           preferences=bpy.context.preferences)


def draw_in_context(ctx, names):
    """poll() and, where it passes, draw_header() and draw() of the panels ``names`` in the
    context ``ctx``. Returns {panel name: RecordingLayout or None (poll failed)}."""
    panels = addon().panels
    out = {}
    for name in names:
        cls = getattr(panels, name)
        if not cls.poll(ctx):
            out[name] = None
            continue
        layout = RecordingLayout()
        self_like = SimpleNamespace(layout=layout, bl_label=cls.bl_label)
        if hasattr(cls, "draw_header"):
            cls.draw_header(self_like, ctx)
        cls.draw(self_like, ctx)
        out[name] = layout
    return out


def draw_panels(obj, scene, names=OBJECT_PANELS + ("RENDER_PT_sph_sampling",)):
    """draw_in_context() for ``obj`` and the phase list's draw_item() for every row."""
    ctx = panel_context(obj, scene)
    out = draw_in_context(ctx, names)
    if obj is not None and hasattr(obj, "sph"):
        ul = addon().panels.SPH_UL_phases
        for i, item in enumerate(obj.sph.phases):
            ul.draw_item(SimpleNamespace(), ctx, RecordingLayout(), obj.sph, item, 0, obj.sph, "active_phase", i)
    return out


# ---- the phase list ------------------------------------------------------------------------

def test_find_add_remove_and_reorder_phases(scene):
    obj, _, _ = particle_object(scene, phases=(3, 5, 9))
    with with_object(obj):
        bpy.ops.sph.sync_phases()
        s = obj.sph
        assert [m.value for m in s.phases] == [3, 5, 9]
        assert [m.name for m in s.phases] == ["Phase 3", "Phase 5", "Phase 9"]
        bpy.ops.sph.sync_phases()                          # idempotent
        assert len(s.phases) == 3
        bpy.ops.sph.phase_add()
        assert [m.value for m in s.phases] == [3, 5, 9, 10] and s.active_phase == 3
        s.phases[3].name = "Renamed"
        bpy.ops.sph.phase_move(direction="UP")
        assert [m.value for m in s.phases] == [3, 5, 10, 9] and s.active_phase == 2
        bpy.ops.sph.phase_move(direction="UP")
        bpy.ops.sph.phase_move(direction="UP")
        assert [m.value for m in s.phases] == [10, 3, 5, 9] and s.active_phase == 0
        assert s.phases[0].name == "Renamed"
        assert bpy.ops.sph.phase_move(direction="UP") == {"CANCELLED"}    # already first
        bpy.ops.sph.phase_move(direction="DOWN")
        assert [m.value for m in s.phases] == [3, 10, 5, 9] and s.active_phase == 1
        bpy.ops.sph.phase_remove()
        assert [m.value for m in s.phases] == [3, 5, 9] and s.active_phase == 1
        s.active_phase = 2
        bpy.ops.sph.phase_remove()
        assert [m.value for m in s.phases] == [3, 5] and s.active_phase == 1
        bpy.ops.sph.phase_remove()
        bpy.ops.sph.phase_remove()
        assert len(s.phases) == 0 and not bpy.ops.sph.phase_remove.poll()
    # the materials follow the phase values, not the row order
    with with_object(obj):
        bpy.ops.sph.sync_phases()
    s.phases[0].emission, s.phases[1].emission, s.phases[2].emission = 1.0, 2.0, 3.0
    s.phases.move(0, 2)
    exported = export()
    k = s.density_scale
    assert exported.particles.phase_values == [3, 5, 9]
    assert [m.emission / k for m in exported.materials] == pytest.approx([1.0, 2.0, 3.0])


def test_keyframes_and_drivers_stay_with_their_phase_when_rows_move_or_go(scene):
    """A row's keyframes are stored under its index (sph.phases[0].emission): moving or
    removing rows renumbers them, so the animation stays on the phase it was keyed on."""
    obj, _, _ = particle_object(scene, phases=(0, 1, 2))
    with with_object(obj):
        bpy.ops.sph.sync_phases()
    s = obj.sph
    for frame, emission in ((1, 0.5), (10, 8.0)):
        s.phases[0].emission = emission                    # Phase 0 keyed 0.5 -> 8
        s.phases[0].keyframe_insert("emission", frame=frame)
    s.phases[2].emission = 3.0
    s.phases[2].keyframe_insert("emission", frame=1)      # Phase 2 keyed constant 3
    driver = s.phases[1].driver_add("absorption").driver  # Phase 1 driven: 7
    driver.type, driver.expression = "SCRIPTED", "7.0"

    def at(frame):
        scene.frame_set(frame)
        return {m.value: (round(m.emission, 4), round(m.absorption, 4)) for m in s.phases}

    before = at(10)
    with with_object(obj):
        s.active_phase = 0
        bpy.ops.sph.phase_move(direction="DOWN")          # rows: 1, 0, 2
        bpy.ops.sph.phase_move(direction="DOWN")          # rows: 1, 2, 0
    assert [m.value for m in s.phases] == [1, 2, 0]
    assert at(10) == before and at(1)[0][0] == 0.5
    s.phases[0].absorption = 1.0                          # the driver still drives Phase 1
    assert at(10)[1][1] == 7.0
    with with_object(obj):
        s.active_phase = 0
        bpy.ops.sph.phase_remove()                        # Phase 1 and its driver go
    assert [m.value for m in s.phases] == [2, 0]
    assert at(10) == {v: before[v] for v in (2, 0)}
    paths = [c.data_path for c in obj.animation_data.drivers]
    assert paths == [], "the removed row's driver was left to drive another row"


def test_phase_properties_come_from_the_material_table(scene):
    table = sys.modules[ADDON + ".kernels.material"].MATERIAL_FIELDS
    props = addon().properties.SPH_PG_phase_material.bl_rna.properties
    for f in table:
        p = props[f.name]
        default = tuple(p.default_array) if f.kind == "COLOR" else p.default
        assert default == pytest.approx(f.default), f.name
        assert p.name == f.label and p.description == f.description, f.name
        if f.kind != "BOOL":
            float_max = float(np.finfo(np.float32).max)
            assert p.hard_min == pytest.approx(-float_max if f.min is None else f.min), f.name
            assert p.hard_max == pytest.approx(float_max if f.max is None else f.max), f.name
    # a phase value without a row renders as a fresh row does: one set of defaults
    obj, _, _ = particle_object(scene, phases=(0, 1))
    obj.sph.phases.add().value = 0
    se = addon().render_engine.scene_export
    fresh, missing = se.phase_material(obj.sph, 0), se.phase_material(obj.sph, 1)
    for f in table:
        assert np.asarray(getattr(fresh, f.name), float) == pytest.approx(
            np.asarray(getattr(missing, f.name), float), rel=1e-6), f.name


def test_presets_set_the_active_phase(scene):
    obj, _, _ = particle_object(scene, phases=(0, 1, 2, 3))
    with with_object(obj):
        bpy.ops.sph.sync_phases()
        for i, preset in enumerate(("WATER", "GAS", "AIR_BUBBLE_SURFACE", "SOLID_BOUNDARY")):
            obj.sph.active_phase = i
            bpy.ops.sph.phase_preset(preset=preset)
    water, gas, bubble, solid = obj.sph.phases
    assert water.visible and water.absorption > 0 and 0 < water.surface_opacity < 0.5
    assert water.color[2] > water.color[0]                                 # blue
    assert gas.surface_opacity == 0 and gas.absorption < water.absorption
    assert bubble.surface_opacity == 1 and bubble.absorption == 0 and bubble.emission == 0
    assert bubble.surface_color[0] > 5 * bubble.surface_color[1] and max(bubble.specular_color) > 0.5
    assert solid.surface_opacity == 1 and solid.visible
    assert solid.absorption == 0 and solid.emission == 0 and solid.scattering == 0
    assert solid.surface_color[0] == pytest.approx(solid.surface_color[2])  # grey
    m = export().materials
    assert m[3].surface_opacity == 1 and m[3].absorption == 0 and m[3].emission == 0


@pytest.mark.parametrize("look", ["MATERIALS", "SPEED"])
def test_demo_materials_look(scene, tmp_image, capfd, look):
    bpy.ops.sph.add_demo_dataset(count=2000, look=look)
    obj = bpy.data.objects["SPH Demo"]
    water, air, solid = sorted(obj.sph.phases, key=lambda m: m.value)
    assert 0 < water.surface_opacity < 0.5 and water.absorption > 0
    assert air.surface_opacity == 1 and air.surface_color[0] > 0.5 > air.surface_color[1]
    assert solid.surface_opacity == 1 and solid.absorption == 0
    assert water.use_transfer == (look == "SPEED") and not air.use_transfer
    if look == "SPEED":
        assert water.tf_attribute == "speed" and export().materials[0].transfer is not None
    capfd.readouterr()
    img = render_to_exr(scene, tmp_image)
    assert np.isfinite(img).all() and np.ptp(img[..., 0]) > 0.05
    assert "warning" not in capfd.readouterr().out


def test_two_objects_with_transfer_functions(scene):
    """Several SPH objects are merged in world space, one phase per (object, value): each
    keeps its own material, attribute and range."""
    a, pos_a, val_a = particle_object(scene, phases=(0, 1), name="A")
    b, pos_b, val_b = particle_object(scene, phases=(0,), name="B")
    b.location = (2, 0, 0)
    for obj in (a, b):
        with with_object(obj):
            bpy.ops.sph.sync_phases()
    ma = a.sph.phases[1]
    add = addon().scene_data.phases.add_transfer_function
    add(a, ma)
    ma.tf_attribute = "temp"
    add(b, b.sph.phases[0])
    b.sph.phases[0].tf_attribute = "velocity:X"
    b.sph.phases[0].emission = 4.0
    ex = export()
    assert len(ex.materials) == 3 and ex.materials[0].transfer is None
    assert ex.materials[1].transfer is not None and ex.materials[2].transfer is not None
    assert ex.materials[2].emission == pytest.approx(4.0 * b.sph.density_scale)
    t = ex.particles.attr_value
    n_a = len(pos_a)
    sel = val_a == 1
    temp = pos_a[sel, 2]
    assert t[:n_a][sel] == pytest.approx((temp - temp.min()) / np.ptp(temp), abs=1e-5)
    assert np.all(t[:n_a][~sel] == 0)
    x = pos_b[:, 0]
    assert t[n_a:] == pytest.approx((x - x.min()) / np.ptp(x), abs=1e-5)


def test_objects_keep_their_own_support_radii(scene):
    """Fluid and boundary objects with different support radii: each particle keeps its
    object's radius in world units (no 'largest' compromise); the render uses them."""
    a, pos_a, _ = particle_object(scene, phases=(0,), name="Fluid")
    b, pos_b, _ = particle_object(scene, phases=(0,), name="Wall", side=10)
    b.location = (0, 0, -1.2)
    b.scale = (2.0, 2.0, 2.0)
    a.sph.support_radius, b.sph.support_radius = 0.2, 0.05
    ex = export()
    ps = ex.particles
    assert ps.support_radius == pytest.approx(0.2)
    assert ps.supports[:len(pos_a)] == pytest.approx(0.2) and ps.supports[len(pos_a):] == pytest.approx(0.1)
    assert not any("support" in w for w in ex.warnings)


# ---- renders follow the settings -----------------------------------------------------------

def test_changing_material_values_changes_the_next_render(scene, tmp_path):
    bpy.ops.sph.add_demo_dataset(count=2000, look="MATERIALS")
    obj = bpy.data.objects["SPH Demo"]
    water = next(m for m in obj.sph.phases if m.value == 0)
    render = lambda tag: render_to_exr(scene, str(tmp_path / f"{tag}.exr"))
    base = render("base")
    assert np.array_equal(render("again"), base)                 # same seed, same image
    changes = [("color", (1.0, 0.0, 0.0)), ("emission", 3.0), ("absorption", 0.1), ("scattering", 2.0),
               ("surface_opacity", 0.9), ("surface_color", (1.0, 1.0, 0.0)), ("visible", False)]
    for prop, value in changes:
        old = getattr(water, prop)
        old = tuple(old) if hasattr(old, "__len__") else old
        setattr(water, prop, value)
        changed = render(prop)
        assert np.abs(changed - base).max() > 1e-3, f"changing {prop} did not change the image"
        setattr(water, prop, old)
    assert np.array_equal(render("restored"), base)
    scene.sph.bisection_steps = 0
    assert np.abs(render("bisection") - base).max() > 0
    scene.sph.bisection_steps = 2
    # a sun lights the surfaces: turning it off changes the image
    sun = next(o for o in scene.objects if o.type == "LIGHT")
    sun.hide_render = True
    assert np.abs(render("no_sun") - base).max() > 1e-3


def test_transfer_function_drives_the_colour(scene, tmp_path):
    obj, _, _ = particle_object(scene, phases=(0,))
    add_camera(scene)
    with with_object(obj):
        bpy.ops.sph.sync_phases()
        bpy.ops.sph.add_transfer_function()
    m = obj.sph.phases[0]
    m.emission, m.absorption = 2.0, 1.0
    m.tf_attribute = "temp"                     # z: red at the bottom, blue at the top
    ramp(m.transfer_ramp, [(1, 0, 0, 1), (0, 0, 1, 1)])
    img = render_to_exr(scene, str(tmp_path / "tf.exr"))
    rows = img[..., :3].sum(1)                 # per image row (row 0 at the bottom)
    lit = rows.sum(1) > 0.1 * rows.sum(1).max()
    lo, hi = np.nonzero(lit)[0][[0, -1]]
    assert rows[lo + 2, 0] > rows[lo + 2, 2] and rows[hi - 2, 2] > rows[hi - 2, 0]
    # a Fixed range whose Min is above its Max runs the ramp backwards (Min at its left end)
    m.tf_range, m.tf_min, m.tf_max = "FIXED", 1.0, 0.0
    flipped = render_to_exr(scene, str(tmp_path / "flipped.exr"))[..., :3].sum(1)
    assert flipped[lo + 2, 2] > flipped[lo + 2, 0] and flipped[hi - 2, 0] > flipped[hi - 2, 2]
    m.use_transfer = False
    plain = render_to_exr(scene, str(tmp_path / "plain.exr"))
    assert np.abs(plain[..., 1] - plain[..., 0]).max() < 1e-4     # grey constant emission colour


# ---- export ---------------------------------------------------------------------------------

def test_export_translates_every_material_value(scene):
    obj, pos, values = particle_object(scene, phases=(0, 1))
    with with_object(obj):
        bpy.ops.sph.sync_phases()
    a, b = obj.sph.phases
    a.color, a.emission, a.absorption, a.scattering, a.anisotropy = (0.1, 0.2, 0.3), 2.0, 3.0, 0.5, 0.7
    a.surface_color, a.specular_color, a.shininess, a.surface_opacity = (0.9, 0.1, 0.2), (0.3, 0.4, 0.5), 12.0, 0.6
    add = addon().scene_data.phases.add_transfer_function
    add(obj, a)
    ramp(a.transfer_ramp, [(1, 0, 0, 0.25), (0, 0, 1, 1)])
    a.tf_attribute = "temp"
    a.tf_volume_color, a.tf_volume_opacity, a.tf_surface_color, a.tf_surface_opacity = False, True, True, False
    b.visible = False
    exported = export()
    k = obj.sph.density_scale
    ma, mb = exported.materials
    assert ma.color == pytest.approx((0.1, 0.2, 0.3)) and ma.emission == pytest.approx(2.0 * k)
    assert ma.absorption == pytest.approx(3.0 * k) and ma.scattering == pytest.approx(0.5 * k)
    assert ma.anisotropy == pytest.approx(0.7) and ma.shininess == pytest.approx(12.0)
    assert ma.surface_color == pytest.approx((0.9, 0.1, 0.2)) and ma.specular_color == pytest.approx((0.3, 0.4, 0.5))
    assert ma.surface_opacity == pytest.approx(0.6)
    se = addon().render_engine.scene_export
    assert ma.rest_density is None                       # measured by the renderer from the data
    assert (ma.tf_volume_color, ma.tf_volume_opacity, ma.tf_surface_color, ma.tf_surface_opacity) == \
        (False, True, True, False)
    table = ma.transfer
    assert table.shape == (256, 4)
    assert table[0] == pytest.approx((1, 0, 0, 0.25), abs=1e-5)
    assert table[-1] == pytest.approx((0, 0, 1, 1), abs=1e-5)
    assert table[128] == pytest.approx((0.498, 0, 0.502, 0.626), abs=0.01)   # linear ramp
    assert mb.transfer is None and not mb.visible
    # the attribute: phase 0's temp normalised to its own range, phase 1 without one
    ps = exported.particles
    in_a = values == 0
    temp = pos[:, 2]
    expect = (temp[in_a] - temp[in_a].min()) / np.ptp(temp[in_a])
    assert ps.attr_value[in_a] == pytest.approx(expect, abs=1e-5)
    assert np.all(ps.attr_value[~in_a] == 0)
    labels = draw_panels(obj, scene)["OBJECT_PT_sph_phase_transfer"].labels()
    assert f"Last render: {temp[in_a].min():.4g} to {temp[in_a].max():.4g}" in labels
    # fixed range, vector magnitude and components
    a.tf_range, a.tf_min, a.tf_max = "FIXED", 0.25, 0.75
    t = export().particles.attr_value[in_a]
    assert t == pytest.approx((temp[in_a] - 0.25) / 0.5, abs=1e-5)
    vel = np.stack([pos[:, 0], 2 * pos[:, 1], np.zeros(len(pos))], 1)[in_a]
    items = {i.identifier for i in a.bl_rna.properties["tf_attribute"].enum_items_static} | \
        {i[0] for i in addon().properties._tf_attribute_items(a, bpy.context)}
    assert {"temp", "phase", "velocity:MAGNITUDE", "velocity:X", "velocity:Y", "velocity:Z"} <= items
    assert "position" not in items
    a.tf_range = "AUTO"
    a.tf_attribute_name, a.tf_component = "velocity", "VALUE"     # a script naming a vector: its magnitude
    assert a.tf_attribute == "velocity:MAGNITUDE"
    t = export().particles.attr_value[in_a]
    speed = np.linalg.norm(vel, axis=1)
    assert t == pytest.approx((speed - speed.min()) / np.ptp(speed), abs=1e-5)
    for ident, expect in (("velocity:MAGNITUDE", np.linalg.norm(vel, axis=1)), ("velocity:Y", vel[:, 1])):
        a.tf_attribute = ident
        assert (a.tf_attribute_name, a.tf_component) == ("velocity", ident.split(":")[1])
        t = export().particles.attr_value[in_a]
        assert t == pytest.approx((expect - expect.min()) / np.ptp(expect), abs=1e-5)


def test_export_lights(scene):
    se = addon().render_engine.scene_export
    sun = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN"))
    sun.rotation_euler = (0.6, 0.2, 0.8)
    sun.data.energy, sun.data.color = 3.0, (1.0, 0.5, 0.25)
    point = bpy.data.objects.new("point", bpy.data.lights.new("point", "POINT"))
    point.location = (1.0, -2.0, 3.0)
    point.data.energy = 250.0
    spot = bpy.data.objects.new("spot", bpy.data.lights.new("spot", "SPOT"))
    spot.rotation_euler = (0.3, -0.4, 0.0)
    spot.data.spot_size, spot.data.spot_blend, spot.data.shadow_soft_size = 0.7, 0.2, 0.0
    area = bpy.data.objects.new("area", bpy.data.lights.new("area", "AREA"))
    area.location, area.rotation_euler, area.scale = (0.0, 1.0, 2.0), (0.5, 0.0, 0.3), (2.0, 1.0, 1.0)
    area.data.shape, area.data.size, area.data.size_y = "ELLIPSE", 0.6, 0.4
    hidden = bpy.data.objects.new("hidden", bpy.data.lights.new("hidden", "POINT"))
    hidden.hide_render = True
    for o in (sun, point, spot, area, hidden):
        scene.collection.objects.link(o)
    bpy.context.view_layer.update()
    lights, warnings = se.export_lights(bpy.context.evaluated_depsgraph_get())
    by_kind = {l.kind: l for l in lights}
    assert len(lights) == 4 and set(by_kind) == {"SUN", "POINT", "SPOT", "AREA"}
    minus_z = -np.array(sun.matrix_world)[:3, 2]
    assert by_kind["SUN"].vector == pytest.approx(minus_z / np.linalg.norm(minus_z), abs=1e-6)
    assert by_kind["SUN"].strength == 3.0 and by_kind["SUN"].color == pytest.approx((1.0, 0.5, 0.25))
    assert by_kind["POINT"].vector == pytest.approx((1.0, -2.0, 3.0)) and by_kind["POINT"].strength == 250.0
    spot_axis = -np.array(spot.matrix_world)[:3, 2]
    assert by_kind["SPOT"].axis == pytest.approx(spot_axis / np.linalg.norm(spot_axis), abs=1e-6)
    assert (by_kind["SPOT"].spot_size, by_kind["SPOT"].spot_blend) == (pytest.approx(0.7), pytest.approx(0.2))
    m = np.array(area.matrix_world)
    a = by_kind["AREA"]
    assert a.round and a.vector == pytest.approx((0.0, 1.0, 2.0), abs=1e-6)
    assert a.half_u == pytest.approx(0.3 * m[:3, 0], abs=1e-6) and a.half_v == pytest.approx(0.2 * m[:3, 1], abs=1e-6)
    assert a.area == pytest.approx(np.pi * 0.6 * 0.4 / 4 * 2.0, rel=1e-5)      # the object's x scale 2
    assert warnings == []
    for i in range(9):                                       # at most 8: the brightest
        o = bpy.data.objects.new(f"p{i}", bpy.data.lights.new(f"p{i}", "POINT"))
        o.data.energy = 1000.0 + i
        scene.collection.objects.link(o)
    bpy.context.view_layer.update()
    lights, warnings = se.export_lights(bpy.context.evaluated_depsgraph_get())
    assert len(lights) == 8 and all(l.strength >= 1000 for l in lights)
    assert any("at most 8" in w for w in warnings)


# ---- undo and files ----------------------------------------------------------------------------

def test_undo_restores_phase_settings(scene):
    """Undo works with the bpy module in background mode once steps are pushed explicitly."""
    obj, _, _ = particle_object(scene, phases=(0, 1), name="U")
    with with_object(obj):
        bpy.ops.sph.sync_phases()
    obj.sph.phases[0].absorption = 1.25
    bpy.ops.ed.undo_push(message="start")
    obj.sph.phases[0].absorption = 7.0
    obj.sph.phases[0].surface_opacity = 0.5
    bpy.ops.ed.undo_push(message="edit")
    with with_object(obj):
        bpy.ops.sph.phase_add()
        bpy.ops.sph.add_transfer_function()
    bpy.ops.ed.undo_push(message="add")
    obj = bpy.data.objects["U"]
    assert len(obj.sph.phases) == 3 and obj.sph.phases[2].transfer_ramp is not None
    bpy.ops.ed.undo()
    obj = bpy.data.objects["U"]                     # undo replaces the data: look it up again
    assert len(obj.sph.phases) == 2 and obj.sph.phases[0].absorption == pytest.approx(7.0)
    bpy.ops.ed.undo()
    obj = bpy.data.objects["U"]
    assert obj.sph.phases[0].absorption == pytest.approx(1.25) and obj.sph.phases[0].surface_opacity == 0
    bpy.ops.ed.redo()
    obj = bpy.data.objects["U"]
    assert obj.sph.phases[0].absorption == pytest.approx(7.0)


def test_save_and_reopen_keeps_every_setting(scene, tmp_path):
    obj, _, _ = particle_object(scene, phases=(0, 1), name="S")
    with with_object(obj):
        bpy.ops.sph.sync_phases()
    a, b = obj.sph.phases
    values = dict(name="Water", visible=False, color=(0.1, 0.2, 0.3), emission=1.5, absorption=2.5,
                  scattering=0.75, anisotropy=-0.4, surface_color=(0.6, 0.5, 0.4), specular_color=(0.9, 0.8, 0.7),
                  shininess=99.0, surface_opacity=0.35, tf_range="FIXED", tf_min=-1.0, tf_max=4.0,
                  tf_volume_color=False, tf_volume_opacity=False, tf_surface_color=True, tf_surface_opacity=True)
    for key, v in values.items():
        setattr(a, key, v)
    addon().scene_data.phases.add_transfer_function(obj, a)
    a.tf_attribute = "velocity:Z"
    stops = [(1, 0, 0, 0.1), (0, 1, 0, 0.5), (0, 0, 1, 0.9)]
    ramp(a.transfer_ramp, stops)
    a.transfer_ramp.color_ramp.elements[1].position = 0.3
    obj.sph.active_phase = 1
    scene.sph.bisection_steps = 5
    path = str(tmp_path / "materials.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.read_homefile(use_empty=True)
    assert "S" not in bpy.data.objects
    bpy.ops.wm.open_mainfile(filepath=path)
    obj = bpy.data.objects["S"]
    a = obj.sph.phases[0]
    for key, v in values.items():
        got = getattr(a, key)
        assert (tuple(got) if hasattr(got, "__len__") and not isinstance(got, str) else got) == pytest.approx(v) \
            if not isinstance(v, str) else got == v, key
    assert (a.tf_attribute, a.tf_attribute_name, a.tf_component) == ("velocity:Z", "velocity", "Z")
    tex = a.transfer_ramp
    assert tex is not None and tex.type == "BLEND" and tex.use_color_ramp
    elements = tex.color_ramp.elements
    assert [e.position for e in elements] == pytest.approx([0.0, 0.3, 1.0])
    assert [tuple(e.color) for e in elements] == [pytest.approx(c) for c in stops]
    assert obj.sph.active_phase == 1 and bpy.context.scene.sph.bisection_steps == 5
    assert export().materials[0].transfer[0] == pytest.approx((1, 0, 0, 0.1), abs=1e-5)


# ---- panels ---------------------------------------------------------------------------------

@pytest.mark.parametrize("count", [1, 8])
def test_panels_draw_for_one_and_eight_phases(scene, count):
    obj, _, _ = particle_object(scene, phases=tuple(range(count)))
    with with_object(obj):
        bpy.ops.sph.sync_phases()
    assert len(obj.sph.phases) == count
    for transfer in (False, True):
        if transfer:
            addon().scene_data.phases.add_transfer_function(obj, obj.sph.phases[0])
        drawn = draw_panels(obj, scene)
        for name in ("OBJECT_PT_sph_particles", "OBJECT_PT_sph_phases", "OBJECT_PT_sph_phase_volume",
                     "OBJECT_PT_sph_phase_surface", "OBJECT_PT_sph_phase_transfer", "RENDER_PT_sph_sampling"):
            assert drawn[name] is not None, name
        assert drawn["OBJECT_PT_sph_source"] is None          # not imported from files
        phases = drawn["OBJECT_PT_sph_phases"]
        assert phases.calls("template_list")[0]["listtype_name"] == "SPH_UL_phases"
        ops = {a["operator"] for a in phases.calls("operator")}
        assert {"sph.phase_add", "sph.phase_remove", "sph.phase_move", "sph.sync_phases"} <= ops
        assert not any("merged" in t for t in phases.labels())
        tf = drawn["OBJECT_PT_sph_phase_transfer"]
        assert bool(tf.calls("template_color_ramp")) == transfer
        assert bool([a for a in tf.calls("operator") if a["operator"] == "sph.add_transfer_function"]) != transfer
        props = {a["property"] for a in drawn["OBJECT_PT_sph_phase_volume"].calls("prop")}
        assert {"color", "emission", "absorption", "scattering", "anisotropy", "visible"} <= props
        props = {a["property"] for a in drawn["OBJECT_PT_sph_phase_surface"].calls("prop")}
        assert {"surface_color", "specular_color", "shininess", "surface_opacity"} <= props
        assert "bisection_steps" in {a["property"] for a in drawn["RENDER_PT_sph_sampling"].calls("prop")}
    # a second row for an existing value is flagged (the first row is the one rendered)
    obj.sph.phases.add().value = 0
    obj.sph.active_phase = len(obj.sph.phases) - 1
    labels = draw_panels(obj, scene)["OBJECT_PT_sph_phases"].labels()
    assert any("has value 0 too" in t for t in labels)
    assert not any("without a material" in t for t in labels)
    # a phase value of the data without a row (a time series' later phase) is flagged
    for i in reversed(range(len(obj.sph.phases))):
        if obj.sph.phases[i].value == 0:
            obj.sph.phases.remove(i)
    labels = draw_panels(obj, scene)["OBJECT_PT_sph_phases"].labels()
    assert any("Phase value 0 in this frame without a material" in t for t in labels), labels


def test_panels_for_objects_that_are_not_particles(scene):
    cam = add_camera(scene)
    drawn = draw_panels(cam, scene)
    assert all(drawn[name] is None for name in OBJECT_PANELS)
    drawn = draw_panels(None, scene)
    assert all(drawn[name] is None for name in OBJECT_PANELS)
    mesh = bpy.data.objects.new("plain", bpy.data.meshes.new("plain"))     # a mesh, not marked, no phases
    scene.collection.objects.link(mesh)
    drawn = draw_panels(mesh, scene)
    assert drawn["OBJECT_PT_sph_particles"] is not None and drawn["OBJECT_PT_sph_phases"] is not None
    assert drawn["OBJECT_PT_sph_phase_volume"] is None                    # no active phase
    assert any("Find Phases" in t for t in drawn["OBJECT_PT_sph_phases"].labels())
    # the other engine: no panel at all
    scene.render.engine = "BLENDER_WORKBENCH"
    drawn = draw_panels(mesh, scene)
    assert all(v is None for v in drawn.values())


# ---- bad input ---------------------------------------------------------------------------------

def test_more_than_eight_phases_warn_in_panel_and_render(scene, tmp_image, capfd):
    obj, _, _ = particle_object(scene, phases=tuple(range(10)), side=20)
    add_camera(scene)
    with with_object(obj):
        bpy.ops.sph.sync_phases()
    assert len(obj.sph.phases) == 10
    labels = draw_panels(obj, scene)["OBJECT_PT_sph_phases"].labels()
    assert any("10 phases" in t and "at most 8" in t for t in labels)
    assert any("values 7..9 are merged" in t for t in labels)
    img = render_to_exr(scene, tmp_image)
    out = capfd.readouterr().out
    assert "SPH Stochastic: warning:" in out and "10 phases found" in out
    assert np.isfinite(img).all() and img[..., :3].max() > 0


def test_missing_transfer_function_attribute(scene, tmp_path, capfd):
    obj, _, _ = particle_object(scene, phases=(0,))
    add_camera(scene)
    with with_object(obj):
        bpy.ops.sph.sync_phases()
    m = obj.sph.phases[0]
    constant = render_to_exr(scene, str(tmp_path / "constant.exr"))
    addon().scene_data.phases.add_transfer_function(obj, m)
    ramp(m.transfer_ramp, [(1, 0, 0, 1), (0, 1, 0, 1)])
    m.tf_attribute_name, m.tf_component = "no_such_attribute", "VALUE"
    assert m.tf_attribute == "no_such_attribute"                # shown as a (missing) entry
    labels = draw_panels(obj, scene)["OBJECT_PT_sph_phase_transfer"].labels()
    assert any("'no_such_attribute' not found" in t for t in labels)
    capfd.readouterr()
    img = render_to_exr(scene, str(tmp_path / "missing.exr"))
    out = capfd.readouterr().out
    assert "SPH Stochastic: warning:" in out and "no_such_attribute" in out and "constant material" in out
    assert np.allclose(img, constant, atol=1e-6)                 # falls back to the constant material
    ex = export()
    assert ex.materials[0].transfer is None and any("no_such_attribute" in w for w in ex.warnings)
    # a vector's component that the attribute does not have is missing too
    m.tf_attribute_name, m.tf_component = "temp", "X"
    assert export().materials[0].transfer is None
    m.tf_attribute = "temp"
    assert export().materials[0].transfer is not None


@pytest.mark.parametrize("case", ["integer floats", "fractional floats"])
def test_float_phase_attribute(scene, tmp_image, capfd, case):
    obj, pos, values = particle_object(scene, phases=(0, 2), phase_type="FLOAT")
    if case == "fractional floats":
        vals = values.astype(np.float32) + 0.5
        obj.data.attributes["phase"].data.foreach_set("value", vals)
    add_camera(scene)
    scan = addon().scene_data.phases.scan_phases(obj)
    labels = draw_panels(obj, scene)["OBJECT_PT_sph_phases"].labels()
    assert any("float attribute" in t for t in labels)
    with with_object(obj):
        bpy.ops.sph.sync_phases()
    if case == "integer floats":
        assert scan.problem is None and scan.values == [0, 2]
        assert [m.value for m in obj.sph.phases] == [0, 2]
        obj.sph.phases[1].emission = 0
        img = render_to_exr(scene, tmp_image)
        assert export().particles.phase_values == [0, 2]
        assert img[..., :3].max() > 0
        return
    assert scan.problem == "non_integer" and [m.value for m in obj.sph.phases] == [0]
    assert any("non-integer" in t for t in labels)
    scene.render.film_transparent = True
    capfd.readouterr()
    with pytest.raises(RuntimeError, match="SPH Stochastic"):
        render_to_exr(scene, tmp_image)
    out = capfd.readouterr().out
    assert "SPH Stochastic: error:" in out and "non-integer" in out and "'phase'" in out
    bpy.data.images["Render Result"].save_render(tmp_image, scene=scene)
    assert np.abs(read_exr(tmp_image)).max() == 0


def test_attributes_geometry_nodes_make_are_offered_and_found(scene):
    """A Store Named Attribute modifier writes 'phase' (x > 0.5) and 'speed': Find Phases finds
    both phases and the attribute menu offers 'speed' (they read the object's own mesh, which
    has neither: one phase, and choosing 'speed' raised)."""
    obj, _, _ = particle_object(scene, phases=(0,), phase_type=None)
    obj.sph.phase_attribute = "phase"
    tree, n_in, n_out = geometry_node_tree("store")
    position = tree.nodes.new("GeometryNodeInputPosition")
    xyz = tree.nodes.new("ShaderNodeSeparateXYZ")
    half = tree.nodes.new("FunctionNodeCompare")
    half.inputs[1].default_value = 0.5
    store_phase, store_speed = (tree.nodes.new("GeometryNodeStoreNamedAttribute") for _ in range(2))
    store_phase.data_type, store_speed.data_type = "INT", "FLOAT"
    store_phase.inputs["Name"].default_value, store_speed.inputs["Name"].default_value = "phase", "speed"
    links = tree.links
    links.new(position.outputs[0], xyz.inputs[0])
    links.new(xyz.outputs[0], half.inputs[0])
    links.new(n_in.outputs[0], store_phase.inputs[0])
    links.new(half.outputs[0], store_phase.inputs["Value"])
    links.new(store_phase.outputs[0], store_speed.inputs[0])
    links.new(xyz.outputs[2], store_speed.inputs["Value"])
    store_vel = tree.nodes.new("GeometryNodeStoreNamedAttribute")
    store_vel.data_type, store_vel.inputs["Name"].default_value = "FLOAT_VECTOR", "vel"
    links.new(store_speed.outputs[0], store_vel.inputs[0])
    links.new(position.outputs[0], store_vel.inputs["Value"])
    links.new(store_vel.outputs[0], n_out.inputs[0])
    obj.modifiers.new("store", "NODES").node_group = tree
    bpy.context.view_layer.update()
    assert "speed" not in obj.data.attributes                 # only the evaluated geometry has it
    with with_object(obj):
        bpy.ops.sph.sync_phases()
        assert sorted(m.value for m in obj.sph.phases) == [0, 1]
        obj.sph.active_phase = 0
        bpy.ops.sph.add_transfer_function()
    row = obj.sph.phases[0]
    assert "speed" in [c[0] for c in sys.modules[ADDON + ".scene_data.attributes"].transfer_choices(row)]
    row.tf_attribute = "speed"
    assert row.tf_attribute_name == "speed"
    # a vector stored with component VALUE (a script's) shows as its magnitude in the menu
    attributes = sys.modules[ADDON + ".scene_data.attributes"]
    row.tf_attribute_name, row.tf_component = "vel", "VALUE"
    assert attributes.transfer_choices(row)[attributes.transfer_choice_index(row)][0] == "vel:MAGNITUDE"


def test_more_phases_than_rendered_across_objects_are_named_by_object_and_phase(scene):
    """Two objects of phases 0-4: ten phases, eight rendered; the warning names the phases
    drawn with another's material by object and phase (it named "phases 7..9", slot numbers
    no phase has)."""
    a, _, _ = particle_object(scene, phases=(0, 1, 2, 3, 4), name="A")
    b, _, _ = particle_object(scene, phases=(0, 1, 2, 3, 4), name="B")
    b.location.x = 2.0
    for obj in (a, b):
        with with_object(obj):
            bpy.ops.sph.sync_phases()
    warnings = export().warnings
    merged = [w for w in warnings if "at most 8" in w]
    assert merged and "B: Phase 2 (2), B: Phase 3 (3), B: Phase 4 (4)" in merged[0], warnings
    assert not any("phases 7..9" in w for w in warnings)


def test_a_pushed_down_strips_keyframes_follow_their_row_too(scene):
    """An NLA strip's action has its own slot: its curves are renumbered with the row (they
    were filtered by the active action's slot and left naming the old index)."""
    from conftest import particle_block
    obj, _ = particle_block(scene)
    s = obj.sph
    for v in (1, 2):
        m = s.phases.add()
        m.value = v
    for frame, e in ((1, 0.5), (10, 8.0)):
        s.phases[0].emission = e
        s.phases[0].keyframe_insert("emission", frame=frame)          # row 0 (value 0) keyed
    anim = obj.animation_data
    pushed = anim.action
    track = anim.nla_tracks.new()
    track.strips.new("pushed", 1, pushed)                            # Push Down
    anim.action = None
    obj.keyframe_insert("location", frame=1)                         # a new active action
    assert anim.action is not None and anim.action != pushed
    with bpy.context.temp_override(object=obj, active_object=obj):
        s.active_phase = 0
        bpy.ops.sph.phase_move(direction="DOWN")                     # rows: 1, 0, 2
    assert [m.value for m in s.phases] == [1, 0, 2]
    def paths(action):
        if hasattr(action, "layers") and action.layers:
            return [c.data_path for l in action.layers for st in l.strips for b in st.channelbags for c in b.fcurves]
        return [c.data_path for c in action.fcurves]
    assert "sph.phases[1].emission" in paths(pushed), "the strip still animates row 0 (now phase 1)"


def test_a_value_without_a_row_does_not_move_the_rows_mattes(scene):
    """Rows 1 and 2; a frame that also holds 0 (no row): the rows keep their mattes, 0 comes
    after them (sorted in, it moved every row's matte in that frame)."""
    from conftest import particle_block
    export = sys.modules[ADDON].render_engine.scene_export
    obj, row = particle_block(scene)
    row.value = 1
    r2 = obj.sph.phases.add()
    r2.value = 2
    attr = obj.data.attributes.new("phase", "INT", "POINT")
    obj.sph.phase_attribute = "phase"
    numbering = {}
    for frame, values in (("A", [1, 2]), ("B", [0, 1, 2])):
        phases = np.asarray(values)[np.arange(1000) % len(values)].astype(np.int32)
        attr.data.foreach_set("value", phases)
        obj.data.update()
        ex = export.export_particles(bpy.context.evaluated_depsgraph_get())
        numbering[frame] = {v: m for v, m in zip(ex.slot_values, ex.matte_index)}
    assert numbering == {"A": {1: 0, 2: 1}, "B": {0: 2, 1: 0, 2: 1}}


def test_a_phases_rest_density_is_drawn_where_masses_come_from_it(scene):
    """With a density attribute the Volume panel shows the phase's Rest Density, which the
    masses (Particle Volume x it) and the invalid densities take (it was reachable from Python
    only), and the particles panel says so (it spoke of the median density)."""
    obj, _, _ = particle_object(scene, phases=(0,))
    with with_object(obj):
        bpy.ops.sph.sync_phases()
    props = lambda: {a["property"] for a in draw_panels(obj, scene)["OBJECT_PT_sph_phase_volume"].calls("prop")}
    assert "rest_density" not in props()                      # no densities: nothing takes it
    obj.data.attributes.new("density", "FLOAT", "POINT")
    obj.sph.density_attribute, obj.sph.particle_volume = "density", 1e-3
    assert "rest_density" in props()
    labels = draw_panels(obj, scene)["OBJECT_PT_sph_particles"].labels()
    assert any("Rest Density" in t for t in labels) and not any("median density (the file" in t for t in labels)


# Rec.709 linear to ACEScg (AP1), the published matrix (Bradford adaptation from D65)
REC709_TO_ACESCG = np.array([[0.6131, 0.3395, 0.0474], [0.0702, 0.9164, 0.0134], [0.0206, 0.1096, 0.8698]])


@pytest.mark.parametrize("working", ["Linear Rec.709", "ACEScg"] if OWN_WORKING_SPACE else ["Linear Rec.709"])
def test_the_presets_and_the_palette_look_the_same_in_another_working_space(scene, working):
    """The phase presets' and the import palette's colours are Rec.709: in an ACEScg file (Blender 5)
    they are written converted, so a preset looks as it does in a Rec.709 file (they were written
    as they are: another hue, the palette's sky blue turned cyan-green)."""
    from kernels.looks import IMPORT_PALETTE
    from kernels.scene import PHASE_PRESETS
    if working != "Linear Rec.709":
        bpy.ops.wm.set_working_color_space(working_space=working, convert_colors=True)
    convert = (lambda c: np.asarray(c)) if working == "Linear Rec.709" else (lambda c: REC709_TO_ACESCG @ c)
    obj, _, _ = particle_object(scene, phases=(0, 1))
    with with_object(obj):
        bpy.ops.sph.sync_phases()
    looks = sys.modules[f"{ADDON}.scene_data.looks"]
    water = obj.sph.phases[0]
    looks.apply_phase_preset(water, "WATER")
    np.testing.assert_allclose(water.color, convert(PHASE_PRESETS["WATER"]["color"]), atol=3e-3)
    np.testing.assert_allclose(water.surface_color, convert(PHASE_PRESETS["WATER"]["surface_color"]), atol=3e-3)
    looks.set_look(obj.sph.phases[1], {"color": IMPORT_PALETTE[0], "emission": 2.0})
    np.testing.assert_allclose(obj.sph.phases[1].color, convert(IMPORT_PALETTE[0]), atol=3e-3)
    assert obj.sph.phases[1].emission == 2.0
