"""The add-on's preferences (properties.SPH_AddonPreferences) as the rest of the add-on uses
them: the OpenCL device the renders run on, the memory budget the readers keep to."""
from __future__ import annotations

from ..readers.budget import set_memory_budget

#: the add-on's package (``bl_ext.<repository>.sph_stochastic``): its preferences' key
ADDON_PACKAGE = __package__.rpartition(".")[0]


def addon_preferences(context):
    """The add-on's preferences, or None (the add-on is not enabled through Blender)."""
    addon = context.preferences.addons.get(ADDON_PACKAGE)
    return None if addon is None else addon.preferences


def use_import_budget(preferences) -> None:
    """Hand the Import Memory Budget of ``preferences`` to the readers (readers/budget.py)."""
    set_memory_budget(fraction=preferences.import_memory_budget)


def apply_import_budget(context):
    """Hand the add-on's Import Memory Budget preference to the readers (before a read)."""
    preferences = addon_preferences(context)
    if preferences is not None:
        use_import_budget(preferences)


#: the OpenCL Device item of a saved device that is not present here
MISSING_DEVICE = "MISSING"


def _listed_devices() -> list:
    """("P:D", its device_identity, its list_devices() row) of each OpenCL device here; [] without OpenCL."""
    from ..kernels.device import device_identity, list_devices
    try:
        rows = list_devices()
    except Exception:  # noqa: BLE001 - no OpenCL at all: only 'Automatic', the render reports what to install
        return []
    return [(f"{row[0]}:{row[1]}", device_identity(rows, row), row) for row in rows]


def device_choices(preferences=None) -> list:
    """The OpenCL Device preference's items: Automatic, then every OpenCL device as
    ``"<platform>:<device>"`` (its position now), then, when ``preferences`` saved a device not
    present here, an item that names it."""
    from ..kernels.device import compile_failure, known_wrong
    items = [("AUTO", "Automatic", "First GPU, else CPU, that compiles kernels and computes them right (or "
                                   "the SPH_OPENCL_DEVICE environment variable)")]
    listed = _listed_devices()
    for key, identity, row in listed:
        why = compile_failure(row)      # once per process: listed is not usable
        wrong = "" if why else known_wrong(row)     # usable when chosen, but its images are wrong
        label = f"{row[3]} (cannot compile)" if why else f"{row[3]} (wrong results)" if wrong else row[3]
        reason = why or wrong
        items.append((key, label, identity + (f": {reason}" if reason else "")))
    saved = "" if preferences is None else saved_device(preferences)
    if saved and saved not in (identity for _, identity, _ in listed):
        items.append((MISSING_DEVICE, f"{saved} (not present)", _missing_device_description(saved, listed)))
    return items


def _missing_device_description(saved: str, listed) -> str:
    """What the item of a saved device not present says: the device of its model renders instead, or nothing."""
    from ..kernels.device import device_identity, identified_device
    rows = [row for _, _, row in listed]
    stand_in, _ = identified_device(rows, saved)
    if stand_in is not None:
        return (f"The saved device {saved} is not present here: renders use {device_identity(rows, stand_in)}, "
                f"of the same model (the GPU a farm's scheduler gave, where the variable SPH_OPENCL_DEVICE names one)")
    return f"The saved device {saved} is not present here: renders fail until another device or Automatic is chosen"


def saved_device(preferences) -> str:
    """The device_identity the OpenCL Device preference saved, "" for Automatic. A preference saved
    before identities (an enum's position) is read as the device at that position now, as it was
    then, and saved as that device's identity; one saved before hardware ids (its name and
    platform, " #n") is read as kernels.device.identified_device does and saved as the identity
    that device has now (with its hardware id), which no later list order moves."""
    if not preferences.device_identity:
        position = _old_device_position(preferences)
        listed = _listed_devices() if position > 0 else []
        if 0 < position <= len(listed):
            preferences.device_identity = listed[position - 1][1]
    elif "[" not in preferences.device_identity:
        _save_hardware_id(preferences)
    return preferences.device_identity


def _save_hardware_id(preferences):
    """Save the identity of the device an identity without a hardware id names (not a stand-in for it)."""
    from ..kernels.device import device_identity, identified_device
    rows = [row for _, _, row in _listed_devices()]
    row, stand_in = identified_device(rows, preferences.device_identity)
    current = device_identity(rows, row) if row is not None and not stand_in else preferences.device_identity
    if current != preferences.device_identity:
        preferences.device_identity = current


def _old_device_position(preferences) -> int:
    """The item position the add-on saved as the OpenCL Device before it saved identities (0
    when none), removed from the preferences: Blender stored the dynamic enum as an integer."""
    from ..versioning import stored_groups
    for group in stored_groups(preferences):
        value = group.get("device") if "device" in group.keys() else None
        if value is not None:
            del group["device"]
            return value if isinstance(value, int) else 0
    return 0


def device_choice_index(preferences) -> int:
    """The position in device_choices(preferences) of the saved device (the enum's get)."""
    saved = saved_device(preferences)
    if not saved:
        return 0
    identities = [identity for _, identity, _ in _listed_devices()]
    return 1 + identities.index(saved) if saved in identities else 1 + len(identities)


def choose_device(preferences, index: int):
    """Save the device of the enum's item at ``index`` by its identity (the enum's set)."""
    items = device_choices(preferences)
    if not 0 <= index < len(items) or items[index][0] == MISSING_DEVICE:
        return
    by_key = {key: identity for key, identity, _ in _listed_devices()}
    preferences.device_identity = by_key.get(items[index][0], "")


def device_preference(context) -> str | None:
    """The preferred device string for kernels.device.get_device (the saved device_identity),
    or None for automatic."""
    preferences = addon_preferences(context)
    if preferences is None:
        return None
    return saved_device(preferences) or None
