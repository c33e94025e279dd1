"""Unit conversions and the paper's speed bands, each defined once.

SI units everywhere inside hwp; km/h only at the edges (configs, profiles, reports).
"""

from __future__ import annotations

__all__ = ["KMH", "MPS_TO_KMH", "kmh_to_mps", "mps_to_kmh", "PAPER_SPEED_BANDS_KMH"]

#: One km/h in m/s.
KMH = 1.0 / 3.6
#: One m/s in km/h.
MPS_TO_KMH = 3.6

#: The paper's four following stages and the speed bands of T_p (Table 2) [km/h].
PAPER_SPEED_BANDS_KMH: tuple[int, ...] = (90, 100, 110, 120)


def kmh_to_mps(speed_kmh):
    """km/h -> m/s (numbers or arrays)."""
    return speed_kmh * KMH


def mps_to_kmh(speed_mps):
    """m/s -> km/h (numbers or arrays)."""
    return speed_mps * MPS_TO_KMH
