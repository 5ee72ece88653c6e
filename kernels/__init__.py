"""Blender-free core of the SPH stochastic renderer: OpenCL device, grid, renderer, readers.

Nothing here imports bpy, so the package works in plain Python scripts, benchmarks and tests.
"""
from .particles import ParticleData, ParticleDataError  # noqa: F401
