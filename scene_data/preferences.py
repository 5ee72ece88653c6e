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


def apply_import_budget(context):
    """Hand the Import Memory Budget preference to the readers (readers/budget.py)."""
    preferences = addon_preferences(context)
    if preferences is not None:
        set_memory_budget(fraction=preferences.import_memory_budget)


def device_preference(context) -> str | None:
    """The preferred device string for kernels.device.get_device, or None for automatic."""
    preferences = addon_preferences(context)
    if preferences is None:
        return None
    choice = preferences.device
    return None if choice in ("", "AUTO") else choice
