"""Material facts the design refers to: magnet grades and densities (with their sources)."""

from __future__ import annotations

NDFEB_DENSITY_KG_M3 = 7500.0  # sintered NdFeB; vendors' listed masses confirm 7.5 g/cm^3
ALNICO_DENSITY_KG_M3 = 7300.0  # cast AlNiCo 5, the switchable half of an electro-permanent magnet

# Sintered NdFeB grade -> nominal remanence Br (T): the midpoint of each grade's Br range in the
# common Chinese-standard grade table, e.g. Vormag Electronics, "Sintered NdFeB magnets",
# http://vormagelectronics.com/NdFeB-magnets.html (N35 1.17-1.21 T, N38 1.22-1.25, N40 1.25-1.28,
# N42 1.28-1.32, N45 1.32-1.38 (its kGs column; the mT column has a typo), N48 1.38-1.42,
# N50 1.40-1.45, N52 1.43-1.48). Shanghai Magnet's table
# (https://en.shanghaimagnet.com/about/Production-Process) agrees within 0.015 T.
GRADES: dict[str, float] = {
    "N35": 1.19,
    "N38": 1.235,
    "N40": 1.265,
    "N42": 1.30,
    "N45": 1.35,
    "N48": 1.40,
    "N50": 1.425,
    "N52": 1.455,
}
MAGNET_SHAPES = ("disc", "block")

# Nickel-plated NdFeB face on face: supermagnete's FAQ gives the shear (sliding) force as
# "approx. 15-25% of the specified adhesive force" (magnet on steel), i.e. mu ~ 0.2.
MAGNET_FACE_FRICTION = 0.2
MAGNET_FACE_FRICTION_SOURCE = "supermagnete FAQ: a sliding force of about 15-25% of the pull"
