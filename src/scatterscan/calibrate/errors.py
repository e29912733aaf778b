"""The calibration error type (one-line messages naming the file, image or key)."""

from __future__ import annotations

__all__ = ["CalibrationError"]


class CalibrationError(ValueError):
    """Calibration input that cannot be used; the one-line message names the image, file or key."""
