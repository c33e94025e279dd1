"""The driver's-eye view: the pinhole projection in closed form, and the leader drawn where it is."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hwp_env.driver_view import (
    LEADER_RGB,
    TRAFFIC_RGB,
    Camera,
    CameraSpec,
    DriverView,
    driver_camera,
    mirror_camera,
    project,
)
from hwp_env.errors import ConfigError
from hwp_env.scene import SceneState, VehiclePose

SPEC = CameraSpec()
#: The leader's net gap the lane-centring pilot keeps at 90 km/h (hwp render, t = 52 s) [m].
PILOT_GAP_M = 44.8


def _scene(leader_lateral_m: float, gap_m: float = PILOT_GAP_M, traffic_x: tuple[float, ...] = (),
           traffic_y: tuple[float, ...] = ()) -> SceneState:
    ego = VehiclePose(100.0, 0.0, 0.0, 25.0, 5.0, 2.1)
    leader = VehiclePose(100.0 + 5.0 + gap_m, leader_lateral_m, 0.0, 25.0, 5.0, 1.9)
    traffic = {"vehicle_id": np.arange(len(traffic_x)), "x_m": np.array(traffic_x, dtype=float),
               "lateral_m": np.array(traffic_y, dtype=float), "speed_mps": np.full(len(traffic_x), 30.0),
               "accel_mps2": np.zeros(len(traffic_x)), "lane": np.ones(len(traffic_x), dtype=int),
               "length_m": 5.0, "width_m": 1.9}
    return SceneState(0.0, ego, leader, 0, True, traffic, (), False, 3, 3.75)


def test_projection_closed_form():
    cam = Camera(0.0, 0.0, 0.0, 1.2, 1000.0, 640.0, 300.0)
    u, v, d = project(cam, [10.0, 20.0, 10.0], [0.0, 1.0, 0.0], [1.2, 1.2, 0.0])
    np.testing.assert_allclose(u, [640.0, 640.0 - 1000.0 / 20.0, 640.0])  # + left is left on screen
    np.testing.assert_allclose(v, [300.0, 300.0, 300.0 + 1000.0 * 1.2 / 10.0])
    np.testing.assert_allclose(d, [10.0, 20.0, 10.0])
    yawed = Camera(0.0, 0.0, math.radians(10.0), 1.2, 1000.0, 640.0, 300.0)
    u, _, _ = project(yawed, 10.0 * math.cos(math.radians(10.0)), 10.0 * math.sin(math.radians(10.0)), 1.2)
    assert float(u) == pytest.approx(640.0)  # a point straight ahead of a yawed camera is centred


def test_mirror_is_a_mirror_image():
    scene = _scene(0.0)
    cam = mirror_camera(scene, SPEC)
    eye = driver_camera(scene, SPEC)
    u, _, d = project(cam, eye.x_m - 30.0, eye.lateral_m + 3.75, 1.2)
    assert float(d) == pytest.approx(30.0) and float(u) < cam.centre_u_px  # behind-left shows left


def test_a_leader_offset_of_0_2_m_moves_its_rear_by_7_px_at_the_pilot_gap():
    cam = driver_camera(_scene(0.0), SPEC)
    rear = 100.0 + 5.0 + PILOT_GAP_M - 2.5
    u0, _, d = project(cam, rear, 0.0, 0.9)
    u2, _, _ = project(cam, rear, 0.2, 0.9)
    assert float(u0 - u2) == pytest.approx(SPEC.focal_px * 0.2 / float(d))
    assert 7.0 < float(u0 - u2) < 8.0  # 7.5 px of a 71 px wide rear (docs/drive.md)


def _leader_columns(surface) -> np.ndarray:
    import pygame

    pixels = pygame.surfarray.array3d(surface)
    return np.flatnonzero(np.all(pixels == np.array(LEADER_RGB), axis=2).any(axis=1))


@pytest.mark.parametrize("lateral", [0.0, 0.2, 0.6, -0.6])
def test_the_leader_is_drawn_where_its_state_projects(lateral: float):
    import pygame

    scene = _scene(lateral, traffic_x=(140.0, 60.0), traffic_y=(3.75, 3.75))
    surface = pygame.Surface((SPEC.width_px, SPEC.height_px))
    DriverView(SPEC).draw(surface, scene, ("status",))
    columns = _leader_columns(surface)
    u, _, _ = project(driver_camera(scene, SPEC), scene.leader.x_m - 2.5, lateral, 0.9)
    # Pixel c covers [c, c + 1); pygame truncates the rectangle's corners to whole pixels.
    assert abs(0.5 * (columns.min() + columns.max() + 1) - float(u)) < 1.5
    assert (columns.max() - columns.min() + 1) == pytest.approx(SPEC.focal_px * 1.9 / (PILOT_GAP_M + 2.3), abs=2)
    traffic = np.all(pygame.surfarray.array3d(surface) == np.array(TRAFFIC_RGB), axis=2)
    left, top, w, h = SPEC.mirror_rect
    assert traffic[left:left + w, top:top + h].any()  # the car behind is in the rear-view strip


@pytest.mark.parametrize("field, value", [("horizontal_fov_deg", 200.0), ("width_px", 10), ("eye_height_m", 0.0)])
def test_bad_camera_spec(field: str, value: float):
    with pytest.raises(ConfigError, match=field):
        CameraSpec(**{field: value})
