"""controllers: the personalised highway pilot and its building blocks.

Pure, simulator-free maths (:mod:`controllers.idm`, :mod:`controllers.lateral`,
:mod:`controllers.steering`), the driver profile format (:mod:`controllers.profiles`), the
compared algorithms of the paper's section 4.1 (:mod:`controllers.algorithms`) and the
pilot that drives the hwp scenarios from their observation (:mod:`controllers.pilot`).
"""

from __future__ import annotations

from controllers.algorithms import LateralBehaviour, PilotSpec, comparison_algorithms
from controllers.idm import (
    IDMParams,
    PersonalHeadway,
    equilibrium_gap_m,
    idm_acceleration,
    idm_acceleration_array,
    idm_time_headway_for,
    realised_time_headway_s,
)
from controllers.lateral import LateralReference, lateral_reference_trajectory, safe_lateral_bound_m
from controllers.pilot import HighwayPilot
from controllers.profiles import DriverProfile, load_profiles, save_profiles, table2_profiles
from hwp_env.dynamics import LateralTrackingGains, lateral_tracking_steering

__all__ = [
    "IDMParams",
    "idm_acceleration",
    "idm_acceleration_array",
    "equilibrium_gap_m",
    "idm_time_headway_for",
    "realised_time_headway_s",
    "PersonalHeadway",
    "LateralReference",
    "lateral_reference_trajectory",
    "safe_lateral_bound_m",
    "LateralTrackingGains",
    "lateral_tracking_steering",
    "DriverProfile",
    "load_profiles",
    "save_profiles",
    "table2_profiles",
    "LateralBehaviour",
    "PilotSpec",
    "comparison_algorithms",
    "HighwayPilot",
]
