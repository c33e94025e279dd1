"""The lateral fitting methods, by name: the one place ``hwp personalize --method`` reads.

Each method is an estimator in scikit-learn's manner: ``__init__`` stores its
hyperparameters, ``fit(cases, affected, *, sample_time_s, bound_m, grid_fit=None)``
returns ``self`` with the learned ``alpha_``, ``tau_s_`` and ``result_`` (a
:class:`~personalization.lateral_fit.LateralFit`). Adding a method is one module with its
estimator and one entry in :data:`LATERAL_METHODS`; the pipeline fits every registered
method, writes each fit into the profiles' details and the summary, and profiles the
drivers with the chosen one.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from numpy.typing import ArrayLike

from hwp_env.errors import ConfigError
from personalization.lateral_fit import (
    POOLED_INCREMENT_S,
    CaseGridFit,
    LateralCase,
    LateralFit,
    fit_paper,
    fit_pooled,
)

__all__ = ["LATERAL_METHODS", "DEFAULT_METHOD", "PaperLateralFit", "PooledLateralFit", "lateral_method"]


class _LateralEstimator:
    """What the registered estimators share: the learned attributes, read from ``result_``."""

    result_: LateralFit

    def _learned(self, result: LateralFit) -> _LateralEstimator:
        self.result_, self.alpha_, self.tau_s_ = result, result.alpha, result.tau_s
        return self


class PaperLateralFit(_LateralEstimator):
    """The paper's fit: the means of the per-case grid optima over the affected cases.

    No hyperparameters: the grid is the paper's (:func:`personalization.lateral_fit.fit_paper`).
    """

    def fit(self, cases: Sequence[LateralCase], affected: ArrayLike, *, sample_time_s: float,
            bound_m: float | None, grid_fit: CaseGridFit | None = None) -> PaperLateralFit:
        return self._learned(fit_paper(cases, affected, sample_time_s=sample_time_s, bound_m=bound_m,
                                       grid_fit=grid_fit))


class PooledLateralFit(_LateralEstimator):
    """Joint least squares over all cases on Eq. 5's increments (:func:`~personalization.lateral_fit.fit_pooled`).

    Args:
        tau_grid_s: candidate reaction times [s]; ``None``: the fine grid of the sample time.
        alpha_range: limits of alpha.
        increment_s: the increment's span [s].
    """

    def __init__(self, tau_grid_s: ArrayLike | None = None, alpha_range: tuple[float, float] = (0.0, 1.0),
                 increment_s: float = POOLED_INCREMENT_S) -> None:
        self.tau_grid_s, self.alpha_range, self.increment_s = tau_grid_s, alpha_range, increment_s

    def fit(self, cases: Sequence[LateralCase], affected: ArrayLike | None = None, *, sample_time_s: float,
            bound_m: float | None, grid_fit: CaseGridFit | None = None) -> PooledLateralFit:
        del affected, grid_fit  # every case counts; no grid needed
        return self._learned(fit_pooled(cases, sample_time_s=sample_time_s, bound_m=bound_m,
                                        tau_grid_s=self.tau_grid_s, alpha_range=self.alpha_range,
                                        increment_s=self.increment_s))


#: Method name -> estimator class. The first entry is the default.
LATERAL_METHODS: dict[str, type[Any]] = {
    "pooled": PooledLateralFit,
    "paper": PaperLateralFit,
}
DEFAULT_METHOD = next(iter(LATERAL_METHODS))


def lateral_method(name: str) -> Any:
    """A fresh estimator of the registered method ``name``.

    Raises:
        ConfigError: ``name`` is not registered.
    """
    if name not in LATERAL_METHODS:
        raise ConfigError(f"method = {name!r} is not one of {tuple(LATERAL_METHODS)}")
    return LATERAL_METHODS[name]()
