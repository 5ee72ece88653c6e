"""Data that older versions of the add-on saved in .blend files, brought up to date when a file
is opened (the load_post handler in handlers.py runs ``migrate`` before anything reads it).

``MIGRATIONS``, oldest first: (version, step). A step finds data in the layout before its
version on an object, converts it and returns True; ``Object.sph_source.version`` then
records the version, so a later step can tell the layouts apart.
"""


def stored_groups(obj):
    """The ID-property groups that may hold an object's (a struct's) bpy.props data: Blender 5 keeps it apart
    from custom properties (bl_system_properties_get), and a file saved by Blender 4 brings it
    into both."""
    groups = []
    system = getattr(obj, "bl_system_properties_get", None)
    if system is not None and system() is not None:
        groups.append(system())
    try:
        obj.keys()
        groups.append(obj)
    except TypeError:       # a struct without custom properties (Blender 5's AddonPreferences)
        pass
    return groups


def _copy(values: dict, target):
    """Saved values onto a PropertyGroup; ``files`` entries become new collection items."""
    for key, value in values.items():
        if key == "files":
            for entry in value:
                _copy(entry, target.files.add())
        elif hasattr(target, key):
            setattr(target, key, value)


def rename_sph_sequence(obj) -> bool:
    """To version 1: ``Object.sph_sequence`` became ``Object.sph_source`` (it holds static
    imports' files too, not only a sequence's)."""
    saved = None
    for group in stored_groups(obj):
        if "sph_sequence" in group.keys():
            saved = saved or group["sph_sequence"].to_dict()
            del group["sph_sequence"]
    if saved is None:
        return False
    _copy(saved, obj.sph_source)
    return True


MIGRATIONS = ((1, rename_sph_sequence),)
SOURCE_VERSION = MIGRATIONS[-1][0]          # the layout Object.sph_source is written in now

# Scene.sph (the render settings): version 1 gave the Custom preset's fields the default
# preset's values as defaults (they had their own: p 0.05-0.5, Coarse Step 1, no interior
# cache, Screen Tolerance 0, Shadow Factor 0.1), so a Custom scene saved before renders with
# the old defaults where its fields were never set
SETTINGS_VERSION = 1
CUSTOM_DEFAULTS_BEFORE_1 = {"p_min": 0.05, "p_max": 0.5, "row_stride": 4.0, "use_interior_cache": False,
                            "cache_cells": 2, "coarse_step": 1, "use_volume_interface_search": True,
                            "screen_tolerance": 0.0, "screen_stride": "4", "interior_step": "1",
                            "shadow_sampling_factor": 0.1}


def migrate_scenes(scenes) -> list:
    """Bring the render settings of scenes saved before SETTINGS_VERSION up to date; returns
    the scenes' names changed. Linked scenes are their own file's."""
    done = []
    for scene in scenes:
        s = getattr(scene, "sph", None)
        if s is None or getattr(scene, "library", None) is not None or s.settings_version >= SETTINGS_VERSION:
            continue
        if s.preset == "CUSTOM":
            for prop, value in CUSTOM_DEFAULTS_BEFORE_1.items():
                if not s.is_property_set(prop):
                    setattr(s, prop, value)
            done.append(scene.name)
        s.settings_version = SETTINGS_VERSION
    return done


def stamp_scenes(scenes):
    """Mark the render settings as written in this version's layout (before a save: a scene
    made in this session has never been migrated, and its unset fields are this version's)."""
    for scene in scenes:
        s = getattr(scene, "sph", None)
        if s is not None and getattr(scene, "library", None) is None and s.settings_version < SETTINGS_VERSION:
            s.settings_version = SETTINGS_VERSION


def migrate(objects) -> list:
    """Bring every object's saved data up to date; returns "object: version" per step done.
    Linked objects are read-only here (their own file is migrated when it is opened)."""
    from .scene_data.series import binding_writes
    done = []
    with binding_writes():                   # load_post loads every frame once afterwards
        for obj in objects:
            if getattr(obj, "library", None) is not None:
                continue
            for version, step in MIGRATIONS:
                try:
                    if step(obj):
                        obj.sph_source.version = version
                        done.append(f"{obj.name}: {version}")
                except Exception as exc:  # noqa: BLE001 - opening a file must never fail because of us
                    print(f"SPH Stochastic: warning: cannot update the saved data of '{obj.name}' "
                          f"to version {version}: {exc}")
    return done
