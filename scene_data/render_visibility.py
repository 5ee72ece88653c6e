"""Which objects a render shows: one home for the render engine (F12 and the viewport leave
the others out, render_engine/scene_export.py) and Set Up Scene (the frame range and framing
take in what the render will show, operators/scene_setup.py)."""
from __future__ import annotations


def rendered_objects(scene) -> tuple[set, set]:
    """(pointers of the objects of ``scene`` and its Background Set scenes in a collection that
    renders, no collection on the way down from the scene's disabled in renders; pointers of
    every object found on the way)."""
    rendered, found, stack, scenes = set(), set(), [], set()
    while scene is not None and scene.as_pointer() not in scenes:
        scenes.add(scene.as_pointer())
        stack.append((scene.collection, True))
        scene = scene.background_set
    while stack:
        collection, renders = stack.pop()
        renders = renders and not collection.hide_render
        pointers = {o.original.as_pointer() for o in collection.objects}
        found |= pointers
        if renders:
            rendered |= pointers
        stack.extend((child, renders) for child in collection.children)
    return rendered, found


def disabled_in_renders(obj, rendered: tuple) -> bool:
    """Disable in Renders (the object's camera icon, or that of every collection it is in;
    ``rendered``: rendered_objects): F12's depsgraph leaves such objects out, the viewport's
    holds them; this engine's viewport leaves them out too, meshes and lamps alike, so it shows
    what F12 renders. An object found in no collection of the scenes is not disabled."""
    original = obj.original
    if getattr(original, "hide_render", False):
        return True
    pointer = original.as_pointer()
    return pointer in rendered[1] and pointer not in rendered[0]


def shown_in_render(scene, objects) -> list:
    """Those of ``objects`` (of ``scene``) its render shows: not Disabled in Renders by
    themselves or by every collection they are in."""
    rendered = rendered_objects(scene)
    return [o for o in objects if not disabled_in_renders(o, rendered)]
