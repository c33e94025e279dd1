"""personalization: from logged driving to personal profiles (paper sections 2.2.2, 3.3).

Simulated driving (``hwp personalize``): :mod:`.discovery` finds each driver's logs and
:mod:`.pipeline` measures every driver and builds the profiles, from :mod:`.similarity`
(the affected test), :mod:`.significance` (pc_a's permutation null, the FDR),
:mod:`.styles` (gaze shares, K-means styles, ANOVA), :mod:`.cluster_validity` (are two
styles warranted?), :mod:`.headway` (the shared T_p rule) and :mod:`.lateral_fit` (alpha,
tau); :mod:`.recovery` scores a result against known truth. Their public API is
re-exported here.

Recorded car following (``hwp calibrate-idm``): :mod:`.car_following` (the pair files),
:mod:`.idm_simulation`, :mod:`.idm_calibration`, :mod:`.idm_validation`,
:mod:`.identifiability`. Naturalistic recordings (``hwp highd``): :mod:`.highd` (the
format), :mod:`.naturalistic` (the analysis). Methods: ``docs/personalization.md``, ``docs/car-following-calibration.md``,
``docs/calibration.md``, ``docs/highd.md``.
"""


from personalization.cluster_validity import GapStatistic, gap_statistic, two_means_wss
from personalization.lateral_fit import (
    PAPER_ALPHA_GRID,
    PAPER_TAU_GRID_S,
    POOLED_INCREMENT_S,
    CaseGridFit,
    LateralCase,
    LateralFit,
    fine_tau_grid_s,
    fit_cases_grid,
    fit_paper,
    fit_pooled,
    grid_squared_errors,
)
from personalization.discovery import DriverLogs, discover_driver_logs
from personalization.pipeline import (
    METHODS,
    STYLE_RULES,
    DriverAnalysis,
    PersonalizationConfig,
    PersonalizationResult,
    analyse_driver,
    personalize,
)
from personalization.recovery import RecoveryReport, recovery_report
from personalization.significance import (
    PermutationTest,
    benjamini_hochberg,
    permutation_test,
    random_derangements,
)
from personalization.similarity import (
    ALIGNMENTS,
    DIRECTIONS,
    TIE_TOLERANCE_M,
    AffectedTest,
    CaseSimilarity,
    case_similarity,
    cross_case_verdicts,
    hausdorff_distance,
    trajectory_points,
)
from personalization.styles import (
    STYLE_NAMES,
    DrivingStyleClustering,
    aoi_anova,
    aoi_proportions,
)

__all__ = [
    "ALIGNMENTS",
    "DIRECTIONS",
    "METHODS",
    "PAPER_ALPHA_GRID",
    "PAPER_TAU_GRID_S",
    "POOLED_INCREMENT_S",
    "STYLE_NAMES",
    "STYLE_RULES",
    "TIE_TOLERANCE_M",
    "AffectedTest",
    "CaseGridFit",
    "CaseSimilarity",
    "DriverAnalysis",
    "DriverLogs",
    "DrivingStyleClustering",
    "GapStatistic",
    "LateralCase",
    "LateralFit",
    "PersonalizationConfig",
    "PermutationTest",
    "PersonalizationResult",
    "RecoveryReport",
    "analyse_driver",
    "aoi_anova",
    "aoi_proportions",
    "benjamini_hochberg",
    "case_similarity",
    "cross_case_verdicts",
    "discover_driver_logs",
    "fine_tau_grid_s",
    "fit_cases_grid",
    "fit_paper",
    "fit_pooled",
    "gap_statistic",
    "grid_squared_errors",
    "hausdorff_distance",
    "permutation_test",
    "personalize",
    "random_derangements",
    "recovery_report",
    "trajectory_points",
    "two_means_wss",
]
