"""personalization: from logged driving to personal profiles (paper sections 2.2.2, 3.3).

The public API of the affected-case test, the driving-style clustering, the alpha/tau
fits and the pipeline is re-exported here; the shared T_p rule lives in
:mod:`personalization.headway`.
"""

from personalization.lateral_fit import (
    PAPER_ALPHA_GRID,
    PAPER_TAU_GRID_S,
    CaseGridFit,
    LateralCase,
    LateralFit,
    fine_tau_grid_s,
    fit_cases_grid,
    fit_paper,
    fit_pooled,
    grid_squared_errors,
)
from personalization.pipeline import (
    METHODS,
    DriverAnalysis,
    DriverLogs,
    PersonalizationConfig,
    PersonalizationResult,
    RecoveryReport,
    analyse_driver,
    discover_driver_logs,
    personalize,
    recovery_report,
)
from personalization.similarity import (
    ALIGNMENTS,
    DIRECTIONS,
    AffectedTest,
    CaseSimilarity,
    case_similarity,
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
    "STYLE_NAMES",
    "AffectedTest",
    "CaseGridFit",
    "CaseSimilarity",
    "DriverAnalysis",
    "DriverLogs",
    "DrivingStyleClustering",
    "LateralCase",
    "LateralFit",
    "PersonalizationConfig",
    "PersonalizationResult",
    "RecoveryReport",
    "analyse_driver",
    "aoi_anova",
    "aoi_proportions",
    "case_similarity",
    "discover_driver_logs",
    "fine_tau_grid_s",
    "fit_cases_grid",
    "fit_paper",
    "fit_pooled",
    "grid_squared_errors",
    "hausdorff_distance",
    "personalize",
    "recovery_report",
    "trajectory_points",
]
