"""Mitsuba 3, the independent renderer (extra ``[validation]``): loading it, matching its
sensors to our cameras, and rendering our scenes with its light transport
(``docs/mitsuba-renderer.md``). Importing this package does not import Mitsuba; the first
render (or :func:`load_mitsuba`) does."""

from .renderer import MitsubaRenderer, MitsubaSettings, check_mitsuba_scene
from .runtime import LLVM_CANDIDATES, VARIANT, MitsubaUnavailable, find_libllvm, load_mitsuba
from .sensors import orthographic_to_world
from .transport import COMPONENTS, TransportSettings

__all__ = ["COMPONENTS", "LLVM_CANDIDATES", "VARIANT", "MitsubaRenderer", "MitsubaSettings",
           "MitsubaUnavailable", "TransportSettings", "check_mitsuba_scene", "find_libllvm",
           "load_mitsuba", "orthographic_to_world"]
