"""Constants shared by the simulator and the reconstruction, each named once.

The paper's rig (Section VI): a 60 cm tank of water with 1 ml of milk in 180 L,
``sigma_t = 1.23e-4 /mm`` and Henyey-Greenstein ``g = 0.714`` (the green channel of
regular milk, Narasimhan et al. 2006). The paper does not give the albedo; milk's
absorption is negligible in the green, so the default albedo is 1. A scan whose
manifest has no ``[medium]`` or no ``[tank]`` is reconstructed with these.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["PAPER_SIGMA_T", "PAPER_G", "PAPER_ALBEDO", "PAPER_TANK_HALF_MM", "PAPER_WALL_MM",
           "N_ACRYLIC", "N_WATER", "paper_tank_box"]

#: The paper's extinction coefficient, 1/mm.
PAPER_SIGMA_T = 1.23e-4
#: The paper's Henyey-Greenstein asymmetry.
PAPER_G = 0.714
#: Single-scattering albedo assumed when none is given.
PAPER_ALBEDO = 1.0
#: Half the side of the paper's cubic tank (inner faces of the medium box), mm.
PAPER_TANK_HALF_MM = 300.0
#: Thickness of the built-in scenes' tank walls (acrylic), mm.
PAPER_WALL_MM = 9.0
#: Refractive index of acrylic (PMMA) at 532 nm.
N_ACRYLIC = 1.49
#: Refractive index of water at 532 nm.
N_WATER = 1.333
#: The model fit's relative noise floor: each pixel's variance holds (this x its
#: prediction)^2, for what the model gets wrong in proportion to the light. A term the
#: model lacks that is smaller than this share of the halo is within it: light scattered
#: twice is added to the fit and the simulator ("auto") where it is at least this share.
REL_FLOOR = 0.03
#: The model fit's pixels are those whose view rays pass within this distance of the beam
#: segment that can hold the point, mm (``FitSettings.radius_mm``).
HALO_RADIUS_MM = 90.0


def paper_tank_box() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The paper's medium box ``(min, max)``, mm: ``[-300, 300]^3``."""
    return np.full(3, -PAPER_TANK_HALF_MM), np.full(3, PAPER_TANK_HALF_MM)
