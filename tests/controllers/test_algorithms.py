from __future__ import annotations

import numpy as np
import pytest

from controllers.algorithms import LateralBehaviour, PilotSpec, comparison_algorithms
from controllers.lateral import lateral_reference_trajectory
from controllers.profiles import DriverProfile, table2_profiles
from hwp_env.errors import ConfigError


def test_affected_driver() -> None:
    driver1 = table2_profiles()[1]
    specs = comparison_algorithms(driver1)
    assert list(specs) == ["P", "C1", "C2"]
    assert specs["P"].lateral == LateralBehaviour("following", 0.913, 1.030)
    assert specs["C1"].lateral == LateralBehaviour("typical", 0.0, 0.0)
    assert specs["C2"].lateral == LateralBehaviour("opposite", -0.913, 1.030)
    for name, spec in specs.items():
        assert spec.name == name
        assert spec.time_headway_s == {90: 1.50, 100: 1.11, 110: 0.85, 120: 1.25}


def test_unaffected_driver() -> None:
    driver0 = table2_profiles()[0]
    specs = comparison_algorithms(driver0)
    assert specs["P"].lateral == LateralBehaviour.typical()
    assert specs["C1"].lateral == LateralBehaviour("following", 1.0, 1.0)
    assert specs["C2"].lateral == LateralBehaviour("opposite", -1.0, 1.0)
    assert all(spec.time_headway_s == dict(driver0.time_headway_s) for spec in specs.values())


def test_every_table2_driver_has_three_algorithms() -> None:
    for profile in table2_profiles():
        specs = comparison_algorithms(profile)
        kinds = {name: spec.lateral.kind for name, spec in specs.items()}
        if profile.style == "affected":
            assert kinds == {"P": "following", "C1": "typical", "C2": "opposite"}
        else:
            assert kinds == {"P": "typical", "C1": "following", "C2": "opposite"}


def test_make_reference_behaviour() -> None:
    leader = 0.3 * np.sin(np.linspace(0.0, 6.0, 300))
    following = LateralBehaviour.following(0.8, 0.4)
    opposite = LateralBehaviour.opposite(-0.8, 0.4)
    ref_f, ref_o = following.make_reference(), opposite.make_reference()
    out_f = np.array([ref_f.update(float(y))[0] for y in leader])
    out_o = np.array([ref_o.update(float(y))[0] for y in leader])
    np.testing.assert_allclose(out_f, lateral_reference_trajectory(leader, 0.8, 0.4, bound_m=0.625))
    np.testing.assert_allclose(out_o, -out_f, atol=1e-12)
    typical = LateralBehaviour.typical().make_reference()
    assert all(typical.update(float(y))[0] == 0.0 for y in leader)
    batch = following.make_reference(n=3)
    assert batch.n == 3 and ref_f.n == 1
    np.testing.assert_array_equal(np.array([batch.update(np.full(3, y)) for y in leader]),
                                  np.repeat(out_f[:, None], 3, axis=1))


def test_affected_driver_without_gain_is_an_error() -> None:
    profile = DriverProfile("x", "affected", {90: 2.0}, 0.0, 0.5)
    with pytest.raises(ConfigError, match=r"driver 'x' is affected but alpha = 0.0 is not in"):
        comparison_algorithms(profile)


@pytest.mark.parametrize(
    ("args", "pattern"),
    [
        (("sideways", 0.0, 0.0), r"kind = 'sideways' is not one of"),
        (("typical", 0.5, 0.0), r"typical behaviour: alpha = 0.5, tau_s = 0.0 must both be 0"),
        (("following", -0.5, 1.0), r"following behaviour: alpha = -0.5 is out of range \(0, 1\]"),
        (("following", 1.5, 1.0), r"following behaviour: alpha = 1.5 is out of range"),
        (("opposite", 0.5, 1.0), r"opposite behaviour: alpha = 0.5 is out of range \[-1, 0\) \(pass the negative gain"),
        (("opposite", -0.5, 2.5), r"opposite behaviour: tau_s = 2.5 is out of range \[0, 2\] s"),
        (("following", float("nan"), 1.0), r"following behaviour: alpha = nan must be finite"),
    ],
)
def test_behaviour_validation(args: tuple, pattern: str) -> None:
    with pytest.raises(ConfigError, match=pattern):
        LateralBehaviour(*args)


def test_pilot_spec_validation() -> None:
    with pytest.raises(ConfigError, match=r"name = 'a b' must be a name of letters, digits"):
        PilotSpec("a b", LateralBehaviour.typical(), {90: 2.0})
    assert PilotSpec("population-average", LateralBehaviour.typical(), {90: 2.0}).name == "population-average"
    assert LateralBehaviour.following(0.913, 1.03).label == "following-a0.913-t1.03"
    assert LateralBehaviour.opposite(-0.5, 1.0).label == "opposite-a0.5-t1"
    with pytest.raises(ConfigError, match=r"lateral = 'typical' must be a LateralBehaviour"):
        PilotSpec("P", "typical", {90: 2.0})  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"time_headway_s = \{\} must be a non-empty mapping"):
        PilotSpec("P", LateralBehaviour.typical(), {})
    spec = PilotSpec("P", LateralBehaviour.typical(), {90: 2.0})
    assert hash(spec) == hash(PilotSpec("P", LateralBehaviour.typical(), {90: 2.0}))
