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


def device_choices() -> list:
    """The OpenCL Device preference's items: Automatic, then every OpenCL device as
    ``"<platform>:<device>"`` (the string kernels.device.get_device takes)."""
    from ..kernels.device import compile_failure, known_wrong, list_devices
    items = [("AUTO", "Automatic", "First GPU, else CPU, that compiles kernels and computes them right (or "
                                   "the SPH_OPENCL_DEVICE environment variable)")]
    try:
        for row in list_devices():
            p, d, platform, name, _ = row
            why = compile_failure(row)      # once per process: listed is not usable
            wrong = "" if why else known_wrong(row)     # usable when chosen, but its images are wrong
            label = f"{name} (cannot compile)" if why else f"{name} (wrong results)" if wrong else name
            reason = why or wrong
            items.append((f"{p}:{d}", label, f"{name} on {platform}" + (f": {reason}" if reason else "")))
    except Exception:  # no OpenCL at all: only 'Automatic', the render reports what to install
        pass
    return items


def device_preference(context) -> str | None:
    """The preferred device string for kernels.device.get_device, or None for automatic."""
    preferences = addon_preferences(context)
    if preferences is None:
        return None
    choice = preferences.device
    return None if choice in ("", "AUTO") else choice
