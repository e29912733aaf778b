"""scatterscan: 3D points on occluded surfaces from scattered laser light.

The method of "Measuring occluded surfaces by observing the scattering of
reflected light in a participating medium" (see ``docs/architecture.md``).
"""

__version__ = "0.1.0"
