"""What the renders of this Blender session found and the panels show (kept in memory, not
saved): the engine writes, the panels read, neither imports the other for it."""

# (object name, phase value) -> (min, max) of the newest render's auto transfer-function range
last_tf_ranges: dict = {}

# (scene name, view layer name) -> ["object: phase (value)" of each phase slot]: what Phase
# Matte k + 1 holds in that layer's newest render (each layer shows its own objects)
last_matte_labels: dict = {}
