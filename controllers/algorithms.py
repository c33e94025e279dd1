"""The proposed pilot P and the comparison algorithms C1 and C2 (paper section 4.1).

All three share one lane keeping (:class:`~controllers.lateral.LateralReference`) and
differ only in its parameters: Typical (lane centring), Following (``alpha > 0``) and
Opposite (``alpha < 0``). :func:`comparison_algorithms` assigns them by the driver's style
as the paper does; every algorithm keeps the driver's own headways. Table: ``docs/pilot.md``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
import re
from typing import Literal

from controllers.lateral import ALPHA_RANGE, TAU_RANGE_S, LateralReference
from controllers.profiles import DriverProfile, FrozenMapping
from hwp_env.checks import check_scalar
from hwp_env.errors import ConfigError

BEHAVIOUR_KINDS = ("typical", "following", "opposite")
"""Lane-keeping behaviours compared in the paper."""

PILOT_NAMES = ("P", "C1", "C2")
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]*")
"""Names of the proposed algorithm and the two comparisons."""

UNAFFECTED_COMPARISON_TAU_S = 1.0
"""Response delay of C1/C2 for unaffected drivers [s] (section 4.1)."""

UNAFFECTED_COMPARISON_ALPHA = 1.0
"""Magnitude of the C1/C2 gain for unaffected drivers [-] (section 4.1)."""


@dataclass(frozen=True)
class LateralBehaviour:
    """Parameters of the lane-keeping reference (Eq. 5) for one algorithm.

    Prefer the constructors :meth:`typical`, :meth:`following` and :meth:`opposite`.

    Attributes:
        kind: ``"typical"`` (alpha = tau = 0), ``"following"`` (alpha in (0, 1]) or
            ``"opposite"`` (alpha in [-1, 0), the stored gain is negative).
        alpha: Sensitivity [-].
        tau_s: Response delay [s] in [0, 2].

    Raises:
        ConfigError: The kind is unknown or alpha/tau do not fit the kind.
    """

    kind: Literal["typical", "following", "opposite"]
    alpha: float = 0.0
    tau_s: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in BEHAVIOUR_KINDS:
            raise ConfigError(f"kind = {self.kind!r} is not one of {BEHAVIOUR_KINDS}")
        who = f"{self.kind} behaviour: "
        object.__setattr__(self, "tau_s", check_scalar(self.tau_s, who + "tau_s", min_val=TAU_RANGE_S[0],
                                                       max_val=TAU_RANGE_S[1], unit="s"))
        low, high = ALPHA_RANGE
        alpha = {"typical": (None, None, "both", ""), "following": (0.0, high, "right", ""),
                 "opposite": (low, 0.0, "left", "(pass the negative gain, e.g. -profile.alpha)")}[self.kind]
        object.__setattr__(self, "alpha", check_scalar(self.alpha, who + "alpha", min_val=alpha[0],
                                                       max_val=alpha[1], include_boundaries=alpha[2],
                                                       unit=alpha[3]))
        if self.kind == "typical" and (self.alpha != 0.0 or self.tau_s != 0.0):
            raise ConfigError(
                f"typical behaviour: alpha = {self.alpha}, tau_s = {self.tau_s} must both be 0 "
                "(lane centring ignores the leader)"
            )

    @property
    def label(self) -> str:
        """A file-name safe name of the behaviour: ``typical``, ``following-a0.913-t1.03``."""
        if self.kind == "typical":
            return "typical"
        return f"{self.kind}-a{abs(self.alpha):.6g}-t{self.tau_s:.6g}"

    @classmethod
    def typical(cls) -> LateralBehaviour:
        """Lane centring: the reference stays on the centre-line."""
        return cls("typical", 0.0, 0.0)

    @classmethod
    def following(cls, alpha: float, tau_s: float) -> LateralBehaviour:
        """Moves with the leader: gain ``alpha`` in (0, 1], delay ``tau_s`` [s]."""
        return cls("following", alpha, tau_s)

    @classmethod
    def opposite(cls, alpha: float, tau_s: float) -> LateralBehaviour:
        """Mirrors the leader: NEGATIVE gain ``alpha`` in [-1, 0), delay ``tau_s`` [s]."""
        return cls("opposite", alpha, tau_s)

    def make_reference(
        self,
        sample_time_s: float = 0.02,
        *,
        bound_m: float = 0.625,
        return_speed_mps: float = 0.3,
        n: int | None = None,
    ) -> LateralReference:
        """A fresh :class:`LateralReference` with these parameters, ``n`` copies of it (default 1)."""
        return LateralReference(self.alpha, self.tau_s, sample_time_s, bound_m=bound_m,
                                return_speed_mps=return_speed_mps, n=n)


@dataclass(frozen=True)
class PilotSpec:
    """One algorithm of the comparison: its name, lateral behaviour and headways.

    Attributes:
        name: the algorithm's name (the paper's ``"P"``, ``"C1"``, ``"C2"``, or a comparator's).
        lateral: Lane-keeping parameters.
        time_headway_s: Time headway T_p [s] per band speed [km/h] (read-only mapping).

    Raises:
        ConfigError: Unknown name or a lateral spec that is not a LateralBehaviour.
    """

    name: str
    lateral: LateralBehaviour
    time_headway_s: Mapping[int, float]

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _NAME.fullmatch(self.name):
            raise ConfigError(f"name = {self.name!r} must be a name of letters, digits, '_', '.' or '-' "
                              f"(the paper's are {', '.join(PILOT_NAMES)})")
        if not isinstance(self.lateral, LateralBehaviour):
            raise ConfigError(f"lateral = {self.lateral!r} must be a LateralBehaviour")
        if not isinstance(self.time_headway_s, Mapping) or not self.time_headway_s:
            raise ConfigError(
                f"time_headway_s = {self.time_headway_s!r} must be a non-empty mapping"
            )
        object.__setattr__(self, "time_headway_s", FrozenMapping(self.time_headway_s))


def comparison_algorithms(profile: DriverProfile) -> dict[str, PilotSpec]:
    """P, C1 and C2 for one driver (section 4.1).

    Args:
        profile: The driver's personalization parameters.

    Returns:
        ``{"P": ..., "C1": ..., "C2": ...}``, all with the driver's own headways.

    Raises:
        ConfigError: An affected driver whose alpha is not in (0, 1] (no Following
            behaviour can be built from it).
    """
    if profile.style == "affected":
        try:
            lateral = {
                "P": LateralBehaviour.following(profile.alpha, profile.tau_s),
                "C1": LateralBehaviour.typical(),
                "C2": LateralBehaviour.opposite(-profile.alpha, profile.tau_s),
            }
        except ConfigError as exc:
            raise ConfigError(
                f"driver {profile.driver_id!r} is affected but alpha = {profile.alpha} is not "
                f"in (0, 1]: {exc}"
            ) from exc
    else:
        lateral = {
            "P": LateralBehaviour.typical(),
            "C1": LateralBehaviour.following(
                UNAFFECTED_COMPARISON_ALPHA, UNAFFECTED_COMPARISON_TAU_S
            ),
            "C2": LateralBehaviour.opposite(
                -UNAFFECTED_COMPARISON_ALPHA, UNAFFECTED_COMPARISON_TAU_S
            ),
        }
    return {
        name: PilotSpec(name, behaviour, profile.time_headway_s)
        for name, behaviour in lateral.items()
    }
