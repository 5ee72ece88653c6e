"""The panels read no particle data: what the phase attribute holds is read when the data
changes (import, a time-series frame, an edit of the attribute, another phase attribute, a
loaded .blend) and the panels' draw() only looks it up. Particle reads are counted by handing
draw() an object whose every particle-level access (foreach_get, an element of an attribute's
data, of the vertices or points) is recorded, and by counting the calls of the one function
that reads the phase attribute."""
import os
import sys

import bpy
import numpy as np
import pytest

from conftest import ADDON
from test_import_series import write_fluid_series
from test_materials import OBJECT_PANELS, draw_in_context, panel_context, particle_object


def addon():
    return sys.modules[ADDON]


def phases_api():
    return sys.modules[ADDON + ".scene_data.phases"]


# ---- an object that records every read of particle data ---------------------------------

RNA_TYPES = (bpy.types.bpy_struct, bpy.types.bpy_prop_collection)


def _is_particle_collection(owner, name):
    """Collections with one element per particle: an attribute's data, a mesh's vertices, a
    point cloud's points."""
    return ((name == "data" and isinstance(owner, bpy.types.Attribute))
            or (name == "vertices" and isinstance(owner, bpy.types.Mesh))
            or (name == "points" and type(owner).__name__ == "PointCloud"))


class Probe:
    """Stands in for a Blender data-block (and everything reached from it): passes every
    access through, and records in ``reads`` each foreach_get and each access to an element
    of a per-particle collection. len() is metadata, not a read."""

    def __init__(self, target, reads, per_particle=False):
        object.__setattr__(self, "_target", target)
        object.__setattr__(self, "_reads", reads)
        object.__setattr__(self, "_per_particle", per_particle)

    def __getattr__(self, name):
        value = getattr(self._target, name)
        if name == "foreach_get":
            def counted(*args):
                self._reads.append(("foreach_get", repr(self._target)))
                return value(*args)
            return counted
        return wrap(value, self._reads, _is_particle_collection(self._target, name))

    def __setattr__(self, name, value):
        raise AssertionError(f"draw() writes {name} on {self._target!r}")

    def __getitem__(self, key):
        if self._per_particle:
            self._reads.append(("element", key))
        return wrap(self._target[key], self._reads)

    def __iter__(self):
        if self._per_particle:
            self._reads.append(("iterate", repr(self._target)))
        return (wrap(item, self._reads) for item in self._target)

    def __len__(self):
        return len(self._target)

    def __bool__(self):
        return True if isinstance(self._target, bpy.types.bpy_struct) else len(self._target) > 0

    def __contains__(self, key):
        return key in self._target


def wrap(value, reads, per_particle=False):
    if isinstance(value, RNA_TYPES):
        return Probe(value, reads, per_particle)
    if callable(value) and not isinstance(value, type):
        return lambda *args, **kwargs: wrap(value(*args, **kwargs), reads)
    return value


def draw_counting(obj, scene, names=OBJECT_PANELS):
    """Draw the object panels with ``obj`` behind a Probe: ({panel: layout or None}, reads)."""
    reads = []
    seen = Probe(obj, reads)
    ctx = panel_context(seen, scene)
    drawn = draw_in_context(ctx, names)
    return drawn, reads


@pytest.fixture
def scans(monkeypatch, addon):
    """Every read of a phase attribute, as the attribute's name."""
    api = phases_api()
    read = api.read_phase_values
    calls = []

    def counted(attr):
        calls.append(attr.name)
        return read(attr)
    monkeypatch.setattr(api, "read_phase_values", counted)
    return calls


def phase_labels(drawn):
    return drawn["OBJECT_PT_sph_phases"].labels()


# ---- the probe sees reads ----------------------------------------------------------------

def test_the_probe_counts_particle_reads(scene):
    obj, _, _ = particle_object(scene, phases=(0, 1))
    reads = []
    seen = Probe(obj, reads)
    attr = seen.data.attributes.get("phase")
    assert len(attr.data) == len(obj.data.vertices) and reads == []       # metadata only
    attr.data.foreach_get("value", np.empty(len(attr.data), np.int32))
    attr.data[0].value
    list(seen.data.vertices)
    assert [r[0] for r in reads] == ["foreach_get", "element", "iterate"]
    # a draw() that scanned the attribute (as it did at every redraw) would be seen
    reads.clear()
    assert phases_api().scan_phases(seen).values == [0, 1]
    assert [r[0] for r in reads] == ["foreach_get"]


# ---- redraws read nothing; edits are read once ------------------------------------------

def test_a_redraw_reads_no_particle_data(scene, scans):
    obj, _, _ = particle_object(scene, phases=tuple(range(10)), side=20)
    bpy.context.view_layer.update()                 # the new object's data: read once
    assert scans == ["phase"]
    with bpy.context.temp_override(object=obj):
        bpy.ops.sph.sync_phases()                    # Find Phases reads it again, on purpose
    assert scans == ["phase", "phase"]
    for _ in range(5):
        drawn, reads = draw_counting(obj, scene)
        assert reads == []
        assert all(drawn[name] is not None for name in ("OBJECT_PT_sph_particles", "OBJECT_PT_sph_phases"))
        assert any("10 phases" in t and "at most 8" in t for t in phase_labels(drawn))
        assert any("values 7..9 are merged" in t for t in phase_labels(drawn))
    assert scans == ["phase", "phase"]


def test_an_edit_of_the_phase_attribute_updates_what_the_panel_shows(scene, scans):
    obj, _, _ = particle_object(scene, phases=(0, 1))
    bpy.context.view_layer.update()
    with bpy.context.temp_override(object=obj):
        bpy.ops.sph.sync_phases()
        bpy.ops.sph.phase_add()                      # value 2: not in the data yet, active
    bpy.context.view_layer.update()
    scans.clear()
    drawn, reads = draw_counting(obj, scene)
    assert reads == [] and "Phase value 2 is not in the data" in phase_labels(drawn)
    obj.data.attributes["phase"].data[5].value = 2   # as the spreadsheet or a script edits it
    bpy.context.view_layer.update()
    assert scans == ["phase"]                         # read once, on the edit
    assert phases_api().stored_scan(obj).values == [0, 1, 2]
    drawn, reads = draw_counting(obj, scene)
    assert reads == [] and not any("not in the data" in t for t in phase_labels(drawn))
    # a whole new layout of values, written as an importer writes it
    values = np.full(len(obj.data.vertices), 7, np.int32)
    obj.data.attributes["phase"].data.foreach_set("value", values)
    obj.data.update()
    bpy.context.view_layer.update()
    assert phases_api().stored_scan(obj).values == [7] and scans == ["phase", "phase"]


def test_settings_that_do_not_change_the_data_read_nothing(scene, scans):
    obj, _, _ = particle_object(scene, phases=(0, 1))
    with bpy.context.temp_override(object=obj):
        bpy.ops.sph.sync_phases()
    bpy.context.view_layer.update()
    scans.clear()
    obj.location.x += 1.0
    obj.sph.support_radius *= 2
    obj.sph.phases[0].absorption = 3.0
    bpy.context.view_layer.update()
    assert scans == []
    assert phases_api().stored_scan(obj).values == [0, 1]


def test_another_phase_attribute_is_read_when_chosen(scene, scans):
    obj, _, _ = particle_object(scene, phases=(0, 1))
    group = obj.data.attributes.new("group", "INT", "POINT")
    group.data.foreach_set("value", np.where(np.arange(len(group.data)) % 2, 4, 3).astype(np.int32))
    obj.data.update()
    bpy.context.view_layer.update()
    scans.clear()
    obj.sph.phase_attribute = "group"
    drawn, reads = draw_counting(obj, scene)          # before the depsgraph update: not read yet
    assert reads == [] and any("not read yet" in t for t in phase_labels(drawn))
    bpy.context.view_layer.update()
    assert scans == ["group"] and phases_api().stored_scan(obj).values == [3, 4]
    obj.sph.phase_attribute = "no_such_attribute"     # found missing without reading anything
    drawn, reads = draw_counting(obj, scene)
    assert reads == [] and any("'no_such_attribute' not found" in t for t in phase_labels(drawn))
    bpy.context.view_layer.update()
    assert scans == ["group"]


# ---- import, time series, a loaded .blend -----------------------------------------------

def test_an_import_and_each_series_frame_store_their_phases(scene, tmp_path, scans):
    fluid_a, _ = write_fluid_series(tmp_path, "Fluid", [100, 120, 140], (0, 0, 0), 1)
    fluid_b, _ = write_fluid_series(tmp_path, "Air", [50, 40, 30], (0.5, 0, 0), 2)
    os.remove(fluid_b[2])                             # frame 3 holds the first fluid only
    scene.frame_start = 1
    scene.frame_set(1)
    obj = addon().operators.import_particles.import_particles(bpy.context, [fluid_a[0], fluid_b[0]])
    api = phases_api()
    assert api.stored_scan(obj).values == [0, 1]      # stored by the import, no update needed
    for frame, expect in ((2, [0, 1]), (3, [0]), (1, [0, 1])):
        before = len(scans)
        scene.frame_set(frame)
        assert api.stored_scan(obj).values == expect
        assert 1 <= len(scans) - before <= 2          # the frame's load, and its depsgraph update
        drawn, reads = draw_counting(obj, scene)
        assert reads == []


def test_a_loaded_blend_has_its_phases_read_on_load(scene, tmp_path, scans):
    obj, _, _ = particle_object(scene, phases=(2, 5), name="Saved")
    with bpy.context.temp_override(object=obj):
        bpy.ops.sph.sync_phases()
    path = str(tmp_path / "phases.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    scans.clear()
    bpy.ops.wm.open_mainfile(filepath=path)
    assert scans == ["phase"]                          # read once, on load
    obj = bpy.data.objects["Saved"]
    drawn, reads = draw_counting(obj, bpy.context.scene)
    assert reads == [] and phases_api().stored_scan(obj).values == [2, 5]
    assert not any("not read yet" in t for t in phase_labels(drawn))
