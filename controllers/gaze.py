"""Eye-gaze model of a human driver: a semi-Markov process over areas of interest (AOIs).

The gaze moves between the AOIs of the paper's Fig. 3 plus ``other``
(:data:`hwp_env.logs.GAZE_AOIS`); each glance lasts a log-normal dwell time and jumps to
another AOI by a Markov chain solved (:func:`transition_matrix`) so that the long-run time
shares equal the driver's proportions. :func:`gaze_sequence` samples it at the eye
tracker's rate (25 Hz). Pure numpy, seeded by the caller's generator. Construction and
sources: ``docs/human-driver-model.md``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from hwp_env.checks import check_known_keys, check_scalar
from hwp_env.errors import ConfigError
from hwp_env.logs import GAZE_AOIS

__all__ = [
    "GAZE_AOIS",
    "GAZE_SCENARIOS",
    "DEFAULT_MEAN_DWELL_S",
    "DEFAULT_DWELL_CV",
    "GAZE_SAMPLE_RATE_HZ",
    "GazeParams",
    "visit_shares",
    "transition_matrix",
    "gaze_sequence",
    "aoi_proportions",
]

#: Scenarios with their own gaze proportions.
GAZE_SCENARIOS: tuple[str, ...] = ("following", "free")

#: Eye-tracker sampling rate of the paper's experiment (SMI ETG glasses) [Hz].
GAZE_SAMPLE_RATE_HZ = 25.0

#: Mean glance (dwell) duration per AOI [s], in :data:`GAZE_AOIS` order: instrument
#: panel glances of about 0.8 s and short "other" glances (mirrors, adjacent traffic),
#: long glances at the road ahead (see docs/human-driver-model.md).
DEFAULT_MEAN_DWELL_S: tuple[float, ...] = (0.8, 1.6, 1.2, 0.6)

#: Coefficient of variation of the log-normal dwell times [-].
DEFAULT_DWELL_CV = 0.6

_MIN_PROPORTION = 1e-3
_MAX_VISIT_SHARE = 0.49


def _check_vector(name: str, value: Any, *, positive: bool) -> tuple[float, ...]:
    try:
        values = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} = {value!r} must be a sequence of {len(GAZE_AOIS)} numbers "
                          f"(one per AOI {GAZE_AOIS})") from None
    if len(values) != len(GAZE_AOIS):
        raise ConfigError(f"{name} = {value!r} must have {len(GAZE_AOIS)} entries, one per AOI "
                          f"{GAZE_AOIS}")
    for aoi, v in zip(GAZE_AOIS, values):
        check_scalar(v, f"{name}[{aoi!r}]", min_val=0.0, include_boundaries="right" if positive else "both")
    return values


def _check_proportions(name: str, value: Any) -> tuple[float, ...]:
    values = _check_vector(name, value, positive=False)
    if abs(sum(values) - 1.0) > 1e-6:
        raise ConfigError(f"{name} = {values} sums to {sum(values):.6g}; the time proportions of "
                          f"the AOIs {GAZE_AOIS} must sum to 1")
    low = [a for a, v in zip(GAZE_AOIS, values) if v < _MIN_PROPORTION]
    if low:
        raise ConfigError(f"{name}[{low[0]!r}] is below {_MIN_PROPORTION}; every AOI needs a "
                          "positive share of time (use at least 0.001)")
    return values


def visit_shares(proportions: Sequence[float], mean_dwell_s: Sequence[float]) -> np.ndarray:
    """Share of glances per AOI that realises the time ``proportions``: ``p_i / m_i``, normalised."""
    visits = np.asarray(proportions, dtype=float) / np.asarray(mean_dwell_s, dtype=float)
    return visits / visits.sum()


@dataclass(frozen=True)
class GazeParams:
    """A driver's gaze behaviour.

    Attributes:
        following_proportions: Share of time per AOI (:data:`GAZE_AOIS` order) in following
            driving, where ``front`` is the leader [-], sums to 1.
        free_proportions: Share of time per AOI in free driving (``front`` is the far road).
        mean_dwell_s: Mean glance duration per AOI [s].
        dwell_cv: Coefficient of variation of the log-normal glance durations [-], (0, 2].

    Raises:
        ConfigError: A vector has the wrong length, negative entries or does not sum to 1;
            or an AOI would need at least half of all glances (raise its mean dwell).
    """

    following_proportions: tuple[float, ...]
    free_proportions: tuple[float, ...]
    mean_dwell_s: tuple[float, ...] = DEFAULT_MEAN_DWELL_S
    dwell_cv: float = DEFAULT_DWELL_CV

    def __post_init__(self) -> None:
        for name in ("following_proportions", "free_proportions"):
            object.__setattr__(self, name, _check_proportions(name, getattr(self, name)))
        object.__setattr__(self, "mean_dwell_s",
                           _check_vector("mean_dwell_s", self.mean_dwell_s, positive=True))
        object.__setattr__(self, "dwell_cv", check_scalar(self.dwell_cv, "dwell_cv", min_val=0.0, max_val=2.0,
                                                          include_boundaries="right"))
        for scenario in GAZE_SCENARIOS:
            shares = visit_shares(self.proportions(scenario), self.mean_dwell_s)
            i = int(np.argmax(shares))
            if shares[i] > _MAX_VISIT_SHARE:
                raise ConfigError(
                    f"{scenario}_proportions[{GAZE_AOIS[i]!r}] = {self.proportions(scenario)[i]:.3f} "
                    f"needs {shares[i]:.0%} of all glances, but a glance is always followed by one "
                    f"elsewhere (at most {_MAX_VISIT_SHARE:.0%}); raise mean_dwell_s[{GAZE_AOIS[i]!r}]")

    def proportions(self, scenario: str) -> tuple[float, ...]:
        """Time proportions for ``"following"`` or ``"free"``."""
        if scenario not in GAZE_SCENARIOS:
            raise ConfigError(f"scenario = {scenario!r} is not one of {GAZE_SCENARIOS}")
        return self.following_proportions if scenario == "following" else self.free_proportions

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (vectors as lists, in :data:`GAZE_AOIS` order)."""
        return {f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v
                for f in fields(self)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> GazeParams:
        """Inverse of :meth:`to_dict`; unknown keys are an error."""
        check_known_keys(data, [f.name for f in fields(cls)], "gaze parameter")
        return cls(**{k: tuple(v) if isinstance(v, (list, tuple)) else v for k, v in data.items()})


def transition_matrix(visit_share: Sequence[float]) -> np.ndarray:
    """Jump matrix with zero diagonal whose stationary distribution is ``visit_share``.

    ``P[i, j] = w_j / (1 - w_i)`` with ``w_i (1 - w_i) = c * pi_i``: every ``w_i`` but the
    largest is on the branch below 1/2; the largest is on the upper branch when the lower
    one cannot make the weights sum to 1. ``c`` is found by bisection.

    Args:
        visit_share: Target stationary distribution of the jumps, each entry in (0, 1/2).

    Returns:
        Row-stochastic matrix, shape (n, n).
    """
    pi = np.asarray(visit_share, dtype=float)
    pi = pi / pi.sum()
    assert np.all(pi > 0.0) and pi.max() < 0.5, "visit shares must be in (0, 1/2)"
    top = int(np.argmax(pi))
    c_max = 1.0 / (4.0 * pi[top])

    def weights(c: float, upper: bool) -> np.ndarray:
        root = np.sqrt(np.maximum(1.0 - 4.0 * c * pi, 0.0))
        w = 0.5 * (1.0 - root)
        if upper:
            w[top] = 0.5 * (1.0 + root[top])
        return w

    upper = weights(c_max, False).sum() < 1.0
    low, high = 0.0, c_max
    for _ in range(200):
        mid = 0.5 * (low + high)
        excess = weights(mid, upper).sum() - 1.0
        # Lower branch: the sum grows with c; upper branch: it shrinks.
        if (excess > 0.0) != upper:
            high = mid
        else:
            low = mid
    w = weights(0.5 * (low + high), upper)
    matrix = w[None, :] / (1.0 - w[:, None])
    np.fill_diagonal(matrix, 0.0)
    return matrix / matrix.sum(axis=1, keepdims=True)


def gaze_sequence(params: GazeParams, scenario: str, duration_s: float,
                  random_state: np.random.Generator, *,
                  sample_rate_hz: float = GAZE_SAMPLE_RATE_HZ) -> tuple[np.ndarray, np.ndarray]:
    """The AOI sampled at ``sample_rate_hz`` over an episode.

    The first AOI is drawn from the time proportions (what a driver looks at, at a random
    instant), the first glance from the full dwell distribution.

    Args:
        params: The driver's gaze parameters.
        scenario: ``"following"`` or ``"free"``.
        duration_s: Episode duration [s], >= 0; samples cover ``[0, duration_s]``.
        random_state: The generator all draws come from.
        sample_rate_hz: Sampling rate [Hz], > 0.

    Returns:
        ``(time_s, aoi)``: float64 sample times ``k / rate`` and int16 AOI codes
        (indices into :data:`GAZE_AOIS`).

    Raises:
        ConfigError: Unknown scenario, negative duration or non-positive rate.
    """
    proportions = np.asarray(params.proportions(scenario))
    duration_s = check_scalar(duration_s, "duration_s", min_val=0.0, unit="s")
    sample_rate_hz = check_scalar(sample_rate_hz, "sample_rate_hz", min_val=0.0, include_boundaries="neither",
                                  unit="Hz")
    n_samples = int(math.floor(duration_s * sample_rate_hz + 1e-9)) + 1
    time_s = np.arange(n_samples, dtype=np.float64) / sample_rate_hz
    means = np.asarray(params.mean_dwell_s)
    sigma = math.sqrt(math.log1p(params.dwell_cv ** 2))
    mu = np.log(means) - 0.5 * sigma * sigma
    cumulative = np.cumsum(transition_matrix(visit_shares(proportions, means)), axis=1)

    states: list[int] = []
    ends: list[float] = []
    state = int(random_state.choice(len(GAZE_AOIS), p=proportions))
    t = 0.0
    # Draw uniforms and normals in blocks: one Python step per glance, no per-call overhead.
    while t <= time_s[-1]:
        block = max(16, int(2.0 * (time_s[-1] - t) / means.min()) // 4)
        uniforms = random_state.random(block)
        normals = random_state.standard_normal(block)
        for u, z in zip(uniforms, normals):
            t += math.exp(mu[state] + sigma * z)
            states.append(state)
            ends.append(t)
            if t > time_s[-1]:
                break
            state = int(np.searchsorted(cumulative[state], u, side="right"))
            state = min(state, len(GAZE_AOIS) - 1)
    index = np.searchsorted(np.asarray(ends), time_s, side="right")
    aoi = np.asarray(states, dtype=np.int16)[index]
    return time_s, aoi


def aoi_proportions(aoi: np.ndarray) -> np.ndarray:
    """Share of samples in each AOI, in :data:`GAZE_AOIS` order."""
    codes = np.asarray(aoi, dtype=np.int64)
    return np.bincount(codes, minlength=len(GAZE_AOIS))[: len(GAZE_AOIS)] / max(codes.size, 1)
