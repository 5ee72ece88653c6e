"""The render settings' Custom fields (Scene.sph, properties.py) of the quality presets' fields
(kernels/scene.py PRESETS): one map, which the preset's update (its values shown in the fields)
and the final render's settings (Custom read through it) share."""


# the render settings' Custom fields of each preset field (kernels/scene.py PRESETS): the panel
# shows a preset's values in them (greyed), and Custom starts from the preset chosen before it
PRESET_PROPERTIES = {"p_min": "p_min", "p_max": "p_max", "row_stride": "row_stride",
                     "coarse_step": "coarse_step", "interior_step": "interior_step",
                     "interior_cache": "use_interior_cache", "cache_cells": "cache_cells",
                     "locate_volume_interfaces": "use_volume_interface_search",
                     "screen_tolerance": "screen_tolerance", "screen_stride": "screen_stride",
                     "shadow_sampling_factor": "shadow_sampling_factor"}


# the fields whose properties are enums: their items are the numbers as strings
ENUM_FIELDS = ("interior_step", "screen_stride")


def preset_property_value(name: str, value):
    """A preset field's value as its property holds it."""
    return str(int(value)) if name in ENUM_FIELDS else value


def preset_field_value(name: str, value):
    """A Custom property's value as the preset field (RenderSettings) takes it."""
    return int(value) if name in ENUM_FIELDS else value
