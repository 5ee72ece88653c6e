"""Data that older versions of the add-on saved in .blend files, brought up to date when a file
is opened (the load_post handler in handlers.py runs ``migrate`` before anything reads it).

``MIGRATIONS``, oldest first: (version, step). A step finds data in the layout before its
version on an object, converts it and returns True; ``Object.sph_source.version`` then
records the version, so a later step can tell the layouts apart.
"""


def _stored_groups(obj):
    """The ID-property groups that may hold an object's bpy.props data: Blender 5 keeps it apart
    from custom properties (bl_system_properties_get), and a file saved by Blender 4 brings it
    into both."""
    groups = [obj]
    system = getattr(obj, "bl_system_properties_get", None)
    if system is not None and system() is not None:
        groups.insert(0, system())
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
    for group in _stored_groups(obj):
        if "sph_sequence" in group.keys():
            saved = saved or group["sph_sequence"].to_dict()
            del group["sph_sequence"]
    if saved is None:
        return False
    _copy(saved, obj.sph_source)
    return True


MIGRATIONS = ((1, rename_sph_sequence),)
SOURCE_VERSION = MIGRATIONS[-1][0]          # the layout Object.sph_source is written in now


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
