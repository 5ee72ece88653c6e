"""The hand-over format of particle data (kernels/particles.py), for the readers.

``readers`` sits beside ``kernels``: inside the add-on both are subpackages of it, in scripts,
benchmarks and tests both are top-level packages (the repository root on sys.path). The
relative import works in the first case only, the absolute one in the second.
"""
try:
    from ..kernels.constants import MAX_PHASES  # noqa: F401
    from ..kernels.particles import (ParticleData, ParticleDataError, float32_about,  # noqa: F401
                                     float32_origin, holds_whole_numbers, merge_particles, printable,
                                     sort_by_id)
except ImportError:      # "attempted relative import beyond top-level package"
    from kernels.constants import MAX_PHASES  # noqa: F401
    from kernels.particles import (ParticleData, ParticleDataError, float32_about,  # noqa: F401
                                   float32_origin, holds_whole_numbers, merge_particles, printable,
                                   sort_by_id)
