from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import hwp_env
from controllers.human import DriverPopulation, HumanDriver, HumanDriverParams
from hwp_env.config import make_config
from hwp_env.errors import ConfigError

HEADWAYS = {90: 1.6, 100: 2.0, 110: 2.4, 120: 2.9}
#: Two following stages (90 and 120 km/h), full 40 s settle: 248 s of driving.
SHORT_FOLLOWING = {"stage_speeds_kmh": [90.0, 120.0]}


def _drive(params: HumanDriverParams, seed: int, env_id: str = "hwp/FollowingDriving-v0",
           config: dict | None = None) -> tuple[object, dict[str, np.ndarray], np.ndarray]:
    env = gym.make(env_id, config=config if config is not None else SHORT_FOLLOWING)
    driver = HumanDriver(params, env.unwrapped.scenario_config, random_state=np.random.default_rng(seed))
    obs, info = env.reset(seed=seed)
    rows, actions, start, done = [info], [], True, False
    while not done:
        action, _ = driver.predict(obs, episode_start=start)
        start = False
        actions.append(action)
        obs, _, terminated, truncated, info = env.step(action)
        rows.append(info)
        done = terminated or truncated
    keys = ("time_s", "time_headway_s", "ego_lateral_offset_m", "leader_lateral_offset_m", "ego_speed_mps",
            "collision", "safe_boundary_crossed")
    data = {k: np.array([np.nan if r[k] is None else r[k] for r in rows], dtype=float) for k in keys}
    return env.unwrapped, data, np.array(actions)


def _steady_headways(env, data) -> list[float]:
    """Mean time headway over the last two case windows of each stage."""
    t, cases = data["time_s"], env.cases
    n = len(env.scenario_config.offset_magnitudes_m)
    means = []
    for k in range(len(env.script.stages)):
        window = (t >= cases[k * n + n - 2].start_s) & (t < cases[k * n + n - 1].end_s)
        means.append(float(np.nanmean(data["time_headway_s"][window])))
    return means


def _fit_response(env, data) -> tuple[float, float]:
    """Joint Eq. 5 fit over all cases: best delay on a 0.02 s grid, least-squares gain."""
    y, leader, dt = data["ego_lateral_offset_m"], data["leader_lateral_offset_m"], 0.02
    best = (np.inf, 0.0, 0.0)
    for tau in np.arange(0.0, 2.001, 0.02):
        d = int(round(tau / dt))
        xs, ys = [], []
        for case in env.cases:
            i0, i1 = int(round(case.start_s / dt)), int(round(case.end_s / dt))
            xs.append(leader[i0 - d:i1 - d] - leader[i0])
            ys.append(y[i0:i1] - y[i0 - 50:i0].mean())
        x, target = np.concatenate(xs), np.concatenate(ys)
        gain = float(x @ target / (x @ x))
        sse = float(((target - gain * x) ** 2).sum())
        best = min(best, (sse, tau, gain))
    return best[1], best[2]


def _case_correlation(env, data) -> float:
    dt = 0.02
    mask = np.zeros(data["time_s"].size, dtype=bool)
    for case in env.cases:
        mask[int(case.start_s / dt):int(case.end_s / dt)] = True
    return float(np.corrcoef(data["ego_lateral_offset_m"][mask], data["leader_lateral_offset_m"][mask])[0, 1])


@pytest.fixture(scope="module")
def affected_run():
    # The full scenario (20 cases): with a 0.1 m wander the fit's error is below 0.15.
    params = HumanDriverParams(HEADWAYS, style="affected", alpha=0.85, tau_s=1.0, reaction_time_s=0.6,
                               gap_estimation_error=0.015, relative_speed_error_per_s=0.0008, wander_sd_m=0.1,
                               lane_bias_m=0.05)
    return (params, *_drive(params, seed=11, config={}))


@pytest.fixture(scope="module")
def unaffected_run():
    params = HumanDriverParams(HEADWAYS, wander_sd_m=0.2, lane_bias_m=-0.1, reaction_time_s=0.8,
                               gap_estimation_error=0.015, relative_speed_error_per_s=0.0008)
    return (params, *_drive(params, seed=12))


@pytest.mark.parametrize("run", ["affected_run", "unaffected_run"])
def test_mean_time_headway_per_stage_matches_the_truth(run, request) -> None:
    params, env, data, _ = request.getfixturevalue(run)
    bands = [int(s.speed_kmh) for s in env.script.stages]
    measured = _steady_headways(env, data)
    truth = [params.time_headway_s[b] for b in bands]
    np.testing.assert_allclose(measured, truth, atol=0.1)
    # ... and it fluctuates: perception errors and the reaction delay move the headway.
    t = data["time_s"]
    case = env.cases[3]
    window = (t >= case.start_s) & (t < case.end_s)
    assert np.nanstd(data["time_headway_s"][window]) > 1e-4
    assert not np.any(data["collision"])


def test_affected_driver_follows_the_leader_with_its_lag_and_gain(affected_run) -> None:
    params, env, data, _ = affected_run
    tau, gain = _fit_response(env, data)
    assert tau == pytest.approx(params.tau_s, abs=0.25)
    assert gain == pytest.approx(params.alpha, abs=0.15)
    assert _case_correlation(env, data) > 0.5


@pytest.mark.parametrize("style, alpha, tau_s", [("unaffected", 0.0, 0.0), ("affected", 0.7, 0.8)])
def test_only_an_affected_driver_reacts_to_the_leaders_lateral_moves(style, alpha, tau_s) -> None:
    # The same driver and seed behind a leader that moves left first, then right first.
    params = HumanDriverParams(HEADWAYS, style=style, alpha=alpha, tau_s=tau_s, wander_sd_m=0.15)
    paths = []
    for direction in ("left", "right"):
        env, data, _ = _drive(params, seed=4, config={"stage_speeds_kmh": [90.0], "first_offset_direction": direction})
        paths.append(data["ego_lateral_offset_m"])
        if style == "unaffected":
            assert abs(_case_correlation(env, data)) < 0.35
    difference = np.max(np.abs(paths[0] - paths[1]))
    if style == "unaffected":
        assert difference < 0.005  # only the leader's tiny longitudinal side effect of steering
    else:
        assert difference > 0.5 * alpha * 0.6


def test_free_driving_lateral_sd_bias_and_cruise_speed() -> None:
    params = HumanDriverParams(HEADWAYS, cruise_speed_mps=31.0, wander_sd_m=0.18, lane_bias_m=0.12)
    _, data, _ = _drive(params, seed=5, env_id="hwp/FreeDriving-v0", config={"duration_s": 150.0})
    y = data["ego_lateral_offset_m"][500:]
    assert 0.1 <= y.std() <= 0.25  # the documented SDLP range at highway speed
    assert y.mean() == pytest.approx(0.12, abs=0.08)
    v = data["ego_speed_mps"][2000:]
    assert v.mean() == pytest.approx(31.0, abs=0.6)
    assert v.max() <= 120.0 / 3.6 + 1e-6


def test_seeded_determinism_and_batch_of_one() -> None:
    params = HumanDriverParams(HEADWAYS, style="affected", alpha=0.5, tau_s=0.7)
    config = {"duration_s": 10.0}
    _, _, first = _drive(params, 3, "hwp/FreeDriving-v0", config)
    _, _, second = _drive(params, 3, "hwp/FreeDriving-v0", config)
    _, _, other = _drive(params, 4, "hwp/FreeDriving-v0", config)
    np.testing.assert_array_equal(first, second)
    assert not np.array_equal(first, other)
    env = gym.make("hwp/FreeDriving-v0", config=config)
    obs, _ = env.reset(seed=0)
    single = HumanDriver(params, env.unwrapped.scenario_config, random_state=np.random.default_rng(9))
    batch = HumanDriver(params, env.unwrapped.scenario_config, random_state=np.random.default_rng(9))
    for _ in range(20):
        a, state = single.predict(obs)
        b, _ = batch.predict(obs[None, :])
        assert state is None and a.shape == (2,) and b.shape == (1, 2) and a.dtype == np.float32
        np.testing.assert_array_equal(a, b[0])
        obs, *_ = env.step(a)


def test_params_round_trip_and_errors() -> None:
    params = HumanDriverParams(HEADWAYS, style="affected", alpha=0.4, tau_s=0.9)
    assert HumanDriverParams.from_dict(params.to_dict()) == params
    with pytest.raises(ConfigError, match=r"cruise_speed_mps = 35.0 is out of range \(0, 33.3333\] m/s"):
        HumanDriverParams(HEADWAYS, cruise_speed_mps=35.0)
    with pytest.raises(ConfigError, match=r"an unaffected driver has alpha = tau_s = 0"):
        HumanDriverParams(HEADWAYS, alpha=0.5)
    with pytest.raises(ConfigError, match=r"alpha = 0.0 is out of range \(0, 1\] for an affected driver"):
        HumanDriverParams(HEADWAYS, style="affected")
    with pytest.raises(ConfigError, match=r"reaction_time_s = -0.1 is out of range \[0, 2\] s"):
        HumanDriverParams(HEADWAYS, reaction_time_s=-0.1)
    with pytest.raises(ConfigError, match=r"time_headway_s\[90\] = 12.0 is out of range \(0, 10\] s"):
        HumanDriverParams({90: 12.0})
    with pytest.raises(ConfigError, match=r"unknown human-driver parameter 'reaction_s'"):
        HumanDriverParams.from_dict({**params.to_dict(), "reaction_s": 1.0})
    with pytest.raises(ConfigError, match=r"random_state must be a numpy.random.Generator"):
        HumanDriver(params, random_state=np.random.RandomState(0))  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"use action_mode='control'"):
        HumanDriver(params, {"action_mode": "reference"}, random_state=np.random.default_rng(0))
    assert dataclasses.is_dataclass(params)


# -- a population over arrays ------------------------------------------------------------------

#: One short stage with its offsets (trials) but a short settle.
POPULATION_CONFIG = {"stage_speeds_kmh": [90.0], "settle_s": 10.0}


def drive_single(driver, seed: int, config: dict, env_id: str = "hwp/FollowingDriving-v0") -> np.ndarray:
    """Actions of one episode of ``gymnasium.make(env_id)`` reset with ``seed``, batch of one."""
    env = gym.make(env_id, config=config)
    obs, _ = env.reset(seed=seed)
    actions, start, done = [], True, False
    while not done:
        action, _ = driver.predict(obs[None, :], episode_start=start)
        start = False
        actions.append(action[0])
        obs, _, terminated, truncated, _ = env.step(action[0])
        done = terminated or truncated
    return np.array(actions)


def drive_batched(policy, n: int, seed: int, config: dict, env_id: str = "hwp/FollowingDriving-v0"
                  ) -> list[np.ndarray]:
    """Each copy's actions over its first episode in ``make_batched(n, seed=seed)``."""
    venv = hwp_env.make_batched(n, config=config, seed=seed, env_id=env_id)
    obs = venv.reset()
    actions: list[list[np.ndarray]] = [[] for _ in range(n)]
    start, finished = np.ones(n, dtype=bool), np.zeros(n, dtype=bool)
    while not finished.all():
        action, _ = policy.predict(obs, episode_start=start)
        for k in np.flatnonzero(~finished):
            actions[k].append(action[k])
        obs, _, dones, _ = venv.step(action)
        start = dones
        finished |= dones
    venv.close()
    return [np.array(a) for a in actions]


POPULATION = [
    HumanDriverParams(HEADWAYS, style="affected", alpha=0.85, tau_s=1.0, reaction_time_s=0.6, lane_bias_m=0.05),
    HumanDriverParams({90: 1.2, 120: 2.0}, wander_sd_m=0.2, lane_bias_m=-0.1, reaction_time_s=0.3,
                      gap_estimation_error=0.05, cruise_speed_mps=30.0),
    HumanDriverParams({100: 1.8}, style="affected", alpha=0.4, tau_s=0.3, reaction_time_s=0.0, tau_case_sd_s=0.3,
                      lateral_gain_per_s=2.0, heading_gain_per_s=6.0, max_accel_mps2=1.5),
]


def test_population_copy_k_is_driver_k_alone() -> None:
    # Copy k of one population object acts exactly as driver k alone with its generator
    # (batch of one), on copy k of the batched simulator = the single env seeded 20 + k.
    seeds = [101, 102, 103]
    config = make_config(POPULATION_CONFIG)
    population = HumanDriver(POPULATION, config, random_state=[np.random.default_rng(s) for s in seeds])
    copies = drive_batched(population, 3, 20, POPULATION_CONFIG)
    for k, (params, seed) in enumerate(zip(POPULATION, seeds)):
        alone = HumanDriver(params, config, random_state=np.random.default_rng(seed))
        np.testing.assert_array_equal(copies[k], drive_single(alone, 20 + k, POPULATION_CONFIG))
        assert population.trial_log(k) == alone.trial_log()
    assert len(population.trial_log(0)) >= 5 and population.trial_log(1) == []  # unaffected: no trials
    assert population.trial_log(7) == []
    assert [t["tau_s"] for t in population.trial_log(0)] != [t["tau_s"] for t in population.trial_log(2)]


def test_one_driver_over_many_envs_draws_in_env_order() -> None:
    # One driver, n envs: env k draws its episode seeds k-th from the shared generator, so
    # a batch equals n batches of one that share the generator in the same order.
    config = make_config({"duration_s": 4.0})
    obs = np.stack([gym.make("hwp/FreeDriving-v0").reset(seed=k)[0] for k in range(4)])
    batch = HumanDriver(POPULATION[0], config, random_state=np.random.default_rng(1))
    shared = np.random.default_rng(1)
    alone = [HumanDriver(POPULATION[0], config, random_state=shared) for _ in range(4)]
    for step in range(30):
        a, _ = batch.predict(obs, episode_start=step == 0)
        b = np.concatenate([d.predict(obs[k:k + 1], episode_start=step == 0)[0] for k, d in enumerate(alone)])
        np.testing.assert_array_equal(a, b)


def test_tracking_target_is_the_path_plus_the_response() -> None:
    params = HumanDriverParams(HEADWAYS, wander_sd_m=0.0, lane_bias_m=0.12)
    driver = HumanDriver(params, random_state=np.random.default_rng(0))
    obs, _ = gym.make("hwp/FreeDriving-v0").reset(seed=0)
    driver.predict(obs)
    np.testing.assert_array_equal(driver.tracking_target_m, [0.12])


def test_population_errors() -> None:
    rng = np.random.default_rng(0)
    with pytest.raises(ConfigError, match=r"a population of 3 drivers needs 3 generators, got 2"):
        HumanDriver(POPULATION, random_state=[rng, rng])
    with pytest.raises(ConfigError, match=r"a population of 3 drivers needs 3 generators, got 1"):
        HumanDriver(POPULATION, random_state=rng)
    with pytest.raises(ConfigError, match=r"random_state must be a numpy.random.Generator.*one per driver"):
        HumanDriver(POPULATION, random_state=[rng, rng, 0])
    with pytest.raises(ConfigError, match=r"params must be HumanDriverParams or a non-empty sequence of them"):
        HumanDriver([], random_state=[])
    population = HumanDriver(POPULATION, random_state=[rng] * 3)
    with pytest.raises(ValueError, match=r"this population of 3 drivers acts on batches of 3 envs"):
        population.predict(np.zeros((2, 18), dtype=np.float32))
    single = HumanDriver(POPULATION[0], random_state=rng)
    with pytest.raises(ConfigError, match=r"DriverPopulation groups' rows must partition 0 .. n - 1"):
        DriverPopulation([(single, [0, 2])])
