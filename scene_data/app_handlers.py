"""Installing Blender application handlers once, however often the add-on is enabled or
reloaded: a handler is known by its function's name, since a reload makes a new function
object and the old one would otherwise stay registered beside it."""


def remove(pairs):
    """Remove every handler named like one of ``pairs`` ((handler list, function), ...)."""
    for handlers, fn in pairs:
        for h in list(handlers):
            if getattr(h, "__name__", None) == fn.__name__:
                handlers.remove(h)


def install(pairs):
    """Append each function to its handler list, after removing any earlier copy."""
    remove(pairs)
    for handlers, fn in pairs:
        handlers.append(fn)
