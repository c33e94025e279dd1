"""The pilots a held-out validation compares: the paper's P, C1, C2 and fair comparators.

A claim that personalization helps needs P to beat pilots that use the same pipeline but
not the driver's own parameters (docs/validation.md):

* ``population-average``: Following with the mean alpha and tau of the drivers the
  pipeline profiled affected, for every driver it profiled affected (Typical otherwise);
* ``style-only``: Following with a fixed, a-priori alpha 0.5 and tau 1.0 s for the drivers
  profiled affected (Typical otherwise): the style without any fitted parameter;
* ``shuffled``: P of another driver of the same profiled style (a seeded derangement),
  headways included;
* ``lane-centring``: Typical for everybody.

All but ``shuffled`` keep the driver's own time headways, so they differ laterally only.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from controllers import comparison_algorithms
from controllers.algorithms import LateralBehaviour, PilotSpec
from controllers.profiles import DriverProfile
from hwp_env.errors import ConfigError

__all__ = ["COMPARATORS", "PAPER_ALGORITHMS", "STYLE_ONLY_ALPHA", "STYLE_ONLY_TAU_S", "comparator_specs"]

PAPER_ALGORITHMS = ("P", "C1", "C2")
#: Every pilot of the held-out validation, P first.
COMPARATORS = (*PAPER_ALGORITHMS, "population-average", "style-only", "shuffled", "lane-centring")
#: The style-only pilot's a-priori parameters (one size for every affected driver).
STYLE_ONLY_ALPHA = 0.5
STYLE_ONLY_TAU_S = 1.0


def _shuffled_partners(profiles: Sequence[DriverProfile], seed: int) -> dict[str, str | None]:
    """Driver -> another driver of the same style (a seeded derangement per style; None if alone)."""
    rng = np.random.default_rng(np.random.SeedSequence((seed, 0x5AFF1E)))
    partner: dict[str, str | None] = {}
    for style in ("affected", "unaffected"):
        ids = [p.driver_id for p in profiles if p.style == style]
        if len(ids) < 2:
            partner.update({i: None for i in ids})
            continue
        order = rng.permutation(len(ids))  # a cycle through a random order: nobody keeps their own
        partner.update({ids[order[k]]: ids[order[(k + 1) % len(ids)]] for k in range(len(ids))})
    return partner


def comparator_specs(profiles: Sequence[DriverProfile], *, seed: int = 0) -> dict[str, dict[str, PilotSpec | None]]:
    """Driver -> comparator -> its pilot (``None`` where a comparator does not exist for the driver).

    Args:
        profiles: the fitted profiles of the whole population (session A).
        seed: seed of the shuffled pilot's pairing.

    Raises:
        ConfigError: no profile given.
    """
    profiles = list(profiles)
    if not profiles:
        raise ConfigError("comparators need at least one fitted profile")
    affected = [p for p in profiles if p.style == "affected"]
    average = LateralBehaviour.following(float(np.mean([p.alpha for p in affected])),
                                         float(np.mean([p.tau_s for p in affected]))) if affected else None
    style_only = LateralBehaviour.following(STYLE_ONLY_ALPHA, STYLE_ONLY_TAU_S)
    partner = _shuffled_partners(profiles, seed)
    by_id = {p.driver_id: p for p in profiles}
    specs: dict[str, dict[str, PilotSpec | None]] = {}
    for profile in profiles:
        own = comparison_algorithms(profile)
        is_affected = profile.style == "affected"
        lateral = {
            "population-average": average if is_affected else LateralBehaviour.typical(),
            "style-only": style_only if is_affected else LateralBehaviour.typical(),
            "lane-centring": LateralBehaviour.typical(),
        }
        row: dict[str, PilotSpec | None] = dict(own)
        for name, behaviour in lateral.items():
            row[name] = PilotSpec(name, behaviour, profile.time_headway_s)
        other = partner[profile.driver_id]
        row["shuffled"] = None if other is None else \
            PilotSpec("shuffled", comparison_algorithms(by_id[other])["P"].lateral, by_id[other].time_headway_s)
        specs[profile.driver_id] = {name: row[name] for name in COMPARATORS}
    return specs
