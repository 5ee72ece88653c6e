"""Blender shader node trees as Cycles reads them, one reading for materials (mesh_export.py)
and the world (world.py): the output node it shades with and what feeds an input socket."""
from __future__ import annotations


def cycles_output(tree, output_type: str = "OUTPUT_MATERIAL"):
    """The output node of ``output_type`` (OUTPUT_MATERIAL, OUTPUT_WORLD) Cycles shades with, as
    Blender picks it: one whose target is Cycles over one for All, the active one among those;
    never an EEVEE one (None: there is none)."""
    best = None
    for node in tree.nodes:
        if node.type != output_type or node.target not in ("ALL", "CYCLES"):
            continue
        if (best is None or (best.target == "ALL" and node.target == "CYCLES")
                or (best.target == node.target and node.is_active_output and not best.is_active_output)):
            best = node
    return best


def linked_output(socket):
    """The output socket feeding ``socket`` through any reroutes and muted nodes (a muted node
    passes its internal link's input through, as Blender renders it: a muted Mix Shader its
    first shader; none: nothing); None where nothing (or a muted link) feeds it."""
    while True:
        links = [link for link in socket.links if not link.is_muted]
        if not links:
            return None
        node = links[0].from_node
        if node.type == "REROUTE":
            socket = node.inputs[0]
        elif node.mute:
            through = [link for link in node.internal_links if link.to_socket == links[0].from_socket]
            if not through:
                return None
            socket = through[0].from_socket
        else:
            return links[0].from_socket


def linked_node(socket):
    """The node of linked_output (None where nothing feeds ``socket``)."""
    output = linked_output(socket)
    return None if output is None else output.node
