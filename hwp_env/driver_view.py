"""The driver's-eye view of ``hwp drive``: a perspective picture of a :class:`SceneState`.

A pinhole camera at the driver's eye (left seat, 1.2 m high) looks along the ego's heading;
:func:`project` maps road-frame points to pixels and :class:`DriverView` draws, with plain
pygame polygons, the sky and verge, the road, its lane lines and ramps, the leader's rear
(orange, :data:`hwp_env.rendering.LEADER_COLOR`), the adjacent traffic (blue), a rear-view
strip (the same projection looking back, mirrored) and a speed readout. Straight lines stay
straight under a pinhole projection, so every road edge is one polygon between its nearest
and farthest visible points. The geometry and the pixel size of a leader offset are derived
in ``docs/drive.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from hwp_env.checks import check_scalar
from hwp_env.scene import SceneState

__all__ = ["CameraSpec", "Camera", "DriverView", "driver_camera", "mirror_camera", "project",
           "LEADER_RGB", "TRAFFIC_RGB"]

#: Colours the view draws the leader and the traffic in (tests find the leader by its colour).
LEADER_RGB = (255, 120, 0)
TRAFFIC_RGB = (70, 130, 230)
_SKY, _VERGE, _ROAD, _RAMP, _LINE = (150, 190, 235), (90, 130, 70), (95, 95, 100), (105, 105, 110), (235, 235, 235)
_DASH_M, _PERIOD_M, _LINE_W_M = 6.0, 12.0, 0.15
_NEAR_M = 0.5
_BODY_BOTTOM_M, _BODY_TOP_M = 0.3, 1.45


@dataclass(frozen=True)
class CameraSpec:
    """Window and eye geometry of the driver's-eye view.

    Attributes:
        width_px, height_px: window size [px].
        horizontal_fov_deg: horizontal field of view [deg]; 40 is what a 16:9 desktop
            monitor subtends at about 85 cm, so objects appear at their true angular size.
        eye_height_m: eye height above the road [m].
        eye_forward_m: eye ahead of the ego's centre [m] (2.3 m behind a 5 m car's front).
        eye_left_m: eye left of the ego's centre line [m] (a left-hand-drive seat).
        horizon_fraction: row of the horizon as a fraction of the height [-].
        draw_distance_m: nothing farther than this is drawn [m].
        mirror_fov_deg: horizontal field of view of the rear-view strip [deg].
    """

    width_px: int = 1280
    height_px: int = 720
    horizontal_fov_deg: float = 40.0
    eye_height_m: float = 1.2
    eye_forward_m: float = 0.2
    eye_left_m: float = 0.35
    horizon_fraction: float = 0.42
    draw_distance_m: float = 300.0
    mirror_fov_deg: float = 30.0

    def __post_init__(self) -> None:
        check_scalar(self.width_px, "width_px", min_val=160, max_val=10000, integer=True, unit="px")
        check_scalar(self.height_px, "height_px", min_val=120, max_val=10000, integer=True, unit="px")
        check_scalar(self.horizontal_fov_deg, "horizontal_fov_deg", min_val=10.0, max_val=150.0, unit="deg")
        check_scalar(self.mirror_fov_deg, "mirror_fov_deg", min_val=10.0, max_val=150.0, unit="deg")
        check_scalar(self.eye_height_m, "eye_height_m", min_val=0.3, max_val=4.0, unit="m")
        check_scalar(self.horizon_fraction, "horizon_fraction", min_val=0.1, max_val=0.9)
        check_scalar(self.draw_distance_m, "draw_distance_m", min_val=20.0, max_val=2000.0, unit="m")

    @property
    def focal_px(self) -> float:
        """Focal length of the main view [px]."""
        return 0.5 * self.width_px / math.tan(math.radians(0.5 * self.horizontal_fov_deg))

    @property
    def mirror_rect(self) -> tuple[int, int, int, int]:
        """Rear-view strip ``(left, top, width, height)`` [px]: top centre of the window."""
        w, h = int(0.34 * self.width_px), int(0.12 * self.height_px)
        return (self.width_px - w) // 2, int(0.02 * self.height_px), w, h


@dataclass(frozen=True)
class Camera:
    """A pinhole camera on the road: eye ``(x_m, lateral_m)``, yaw, looking forward or back."""

    x_m: float
    lateral_m: float
    yaw_rad: float
    height_m: float
    focal_px: float
    centre_u_px: float
    horizon_v_px: float
    backward: bool = False


def driver_camera(scene: SceneState, spec: CameraSpec) -> Camera:
    """The camera at the driver's eye in ``scene`` (main view)."""
    ego = scene.ego
    c, s = math.cos(ego.heading_rad), math.sin(ego.heading_rad)
    x = ego.x_m + spec.eye_forward_m * c - spec.eye_left_m * s
    y = ego.lateral_m + spec.eye_forward_m * s + spec.eye_left_m * c
    return Camera(x, y, ego.heading_rad, spec.eye_height_m, spec.focal_px, 0.5 * spec.width_px,
                  spec.horizon_fraction * spec.height_px)


def mirror_camera(scene: SceneState, spec: CameraSpec) -> Camera:
    """The rear-view camera (same eye, looking back), in the strip's own pixel frame."""
    eye = driver_camera(scene, spec)
    _, _, w, h = spec.mirror_rect
    focal = 0.5 * w / math.tan(math.radians(0.5 * spec.mirror_fov_deg))
    return Camera(eye.x_m, eye.lateral_m, eye.yaw_rad, eye.height_m, focal, 0.5 * w, 0.45 * h, backward=True)


def project(camera: Camera, x_m: Any, lateral_m: Any, z_m: Any = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pixel coordinates ``(u, v)`` of road-frame points and their depth [m] along the view.

    ``u`` grows to the right, ``v`` down; a point left of the eye (``lateral`` + left) is
    left of the centre in both views (the rear view is a mirror image). Points with depth
    below 0.5 m are behind the image plane; their ``u``, ``v`` are meaningless.
    """
    dx = np.asarray(x_m, dtype=float) - camera.x_m
    dy = np.asarray(lateral_m, dtype=float) - camera.lateral_m
    c, s = math.cos(camera.yaw_rad), math.sin(camera.yaw_rad)
    depth = dx * c + dy * s
    left = -dx * s + dy * c
    if camera.backward:
        depth = -depth
    safe = np.maximum(depth, _NEAR_M)
    u = camera.centre_u_px - camera.focal_px * left / safe
    v = camera.horizon_v_px + camera.focal_px * (camera.height_m - np.asarray(z_m, dtype=float)) / safe
    return u, v, depth


class DriverView:
    """Draws :class:`SceneState` frames from the driver's seat onto a pygame surface.

    Args:
        spec: the window and eye geometry.
    """

    def __init__(self, spec: CameraSpec | None = None) -> None:
        import pygame  # only views need pygame

        self.spec = spec or CameraSpec()
        self._pygame = pygame
        if not pygame.font.get_init():
            pygame.font.init()
        self._font_big = pygame.font.Font(None, max(24, self.spec.height_px // 10))
        self._font = pygame.font.Font(None, max(16, self.spec.height_px // 32))
        self._text_cache: dict[tuple[str, int], Any] = {}
        _, _, w, h = self.spec.mirror_rect
        self._mirror = pygame.Surface((w, h))

    # -- primitives ------------------------------------------------------------------------
    def _quads(self, surface: Any, camera: Camera, quads: list[tuple[float, float, float, float, Any]],
               z: float = 0.0) -> None:
        """Flat quads ``(x0, x1, y0, y1, colour)`` at height ``z``, clipped to the view depth range,
        projected in one call and drawn in order."""
        if not quads:
            return
        x0, x1, y0, y1 = (np.array([q[i] for q in quads], dtype=float) for i in range(4))
        if camera.backward:
            lo, hi = camera.x_m - 0.5 * self.spec.draw_distance_m, camera.x_m - _NEAR_M - 0.5
        else:
            lo, hi = camera.x_m + _NEAR_M + 0.5, camera.x_m + self.spec.draw_distance_m
        x0, x1 = np.maximum(x0, lo), np.minimum(x1, hi)
        u, v, _ = project(camera, np.stack([x0, x1, x1, x0], 1), np.stack([y0, y0, y1, y1], 1), z)
        polygon = self._pygame.draw.polygon
        for i in np.flatnonzero(x1 > x0).tolist():
            polygon(surface, quads[i][4], list(zip(u[i].tolist(), v[i].tolist())))

    def _text(self, surface: Any, text: str, pos: tuple[int, int], big: bool = False,
              color: tuple[int, int, int] = (255, 255, 255)) -> None:
        key = (text, int(big))
        image = self._text_cache.get(key)
        if image is None:
            if len(self._text_cache) > 256:
                self._text_cache.clear()
            image = (self._font_big if big else self._font).render(text, True, color)
            self._text_cache[key] = image
        surface.blit(image, pos)

    # -- the world -------------------------------------------------------------------------
    def _road(self, surface: Any, camera: Camera, scene: SceneState) -> None:
        w, n = scene.lane_width_m, scene.lanes_count
        right, left = -0.5 * w, (n - 0.5) * w
        x0, x1 = camera.x_m - 400.0, camera.x_m + 400.0
        quads = [(x0, x1, right, left, _ROAD)]
        ramps = [(r.spawn_x_m - 40.0, r.merge_end_x_m + 30.0) for r in scene.ramps] + \
                [(r.exit_start_x_m - 30.0, r.removal_x_m) for r in scene.ramps]
        ramps = sorted((a, b) for a, b in ramps if b > x0 and a < x1)
        for a, b in ramps:
            quads += [(a, b, right - w, right, _RAMP), (a, b, right - w, right - w + _LINE_W_M, _LINE)]
        half = 0.5 * _LINE_W_M
        quads.append((x0, x1, left - _LINE_W_M, left, _LINE))
        if camera.backward:
            first, last = camera.x_m - 0.5 * self.spec.draw_distance_m, camera.x_m
        else:
            first, last = camera.x_m, camera.x_m + self.spec.draw_distance_m
        dashes = np.arange(math.floor(first / _PERIOD_M) * _PERIOD_M, last, _PERIOD_M).tolist()
        for k in range(1, n):
            y = right + k * w
            quads += [(d, d + _DASH_M, y - half, y + half, _LINE) for d in dashes]
        # The ego lane's right edge: solid, dashed where a ramp lane joins it.
        edges = [(x0, x1)]
        for a, b in ramps:
            edges = [piece for e0, e1 in edges for piece in ((e0, min(e1, a)), (max(e0, b), e1)) if piece[1] > piece[0]]
            quads += [(d, d + _DASH_M, right, right + _LINE_W_M, _LINE) for d in dashes if a <= d < b]
        quads += [(e0, e1, right, right + _LINE_W_M, _LINE) for e0, e1 in edges]
        self._quads(surface, camera, quads)

    def _vehicles(self, surface: Any, camera: Camera, scene: SceneState) -> None:
        """Cars as seen from behind (in the rear view, from the front): one face, wheels, lamps,
        and the roof when the eye is above it; far to near, projected in one call."""
        t = scene.traffic
        n_traffic = len(t["x_m"])
        x = np.concatenate([[scene.leader.x_m] if scene.leader else [], np.asarray(t["x_m"], dtype=float)])
        y = np.concatenate([[scene.leader.lateral_m] if scene.leader else [], np.asarray(t["lateral_m"], dtype=float)])
        psi = np.concatenate([[scene.leader.heading_rad] if scene.leader else [], np.zeros(n_traffic)])
        length = np.concatenate([[scene.leader.length_m] if scene.leader else [], np.full(n_traffic, t["length_m"])])
        width = np.concatenate([[scene.leader.width_m] if scene.leader else [], np.full(n_traffic, t["width_m"])])
        colors = ([LEADER_RGB] if scene.leader else []) + [TRAFFIC_RGB] * n_traffic
        sign = 1.0 if camera.backward else -1.0
        depth = -sign * (x - camera.x_m)
        reach = self.spec.draw_distance_m * (0.5 if camera.backward else 1.0)
        keep = np.flatnonzero((depth > 1.5 + 0.5 * length) & (depth < reach))
        if keep.size == 0:
            return
        keep = keep[np.argsort(-depth[keep])]
        x, y, psi, length, hw = x[keep], y[keep], psi[keep], length[keep], 0.5 * width[keep]
        fx, fy = x + sign * 0.5 * length * np.cos(psi), y + sign * 0.5 * length * np.sin(psi)
        bx, by = x - sign * 0.5 * length * np.cos(psi), y - sign * 0.5 * length * np.sin(psi)
        px = np.stack([fx, bx, bx, fx, fx, fx, fx], 1)
        py = np.stack([fy + hw, by + hw, by - hw, fy - hw, fy + hw, fy - hw, fy], 1)
        pz = np.array([_BODY_TOP_M] * 4 + [_BODY_TOP_M, _BODY_BOTTOM_M, 0.0])
        u, v, d = project(camera, px, py, pz)
        roof = camera.height_m > _BODY_TOP_M  # the roof is seen only from above it
        for i, k in enumerate(keep.tolist()):
            if d[i, :4].min() < _NEAR_M + 0.5:
                continue
            self._car(surface, colors[k], u[i], v[i], roof, camera.backward)

    def _car(self, surface: Any, color: tuple[int, int, int], u: np.ndarray, v: np.ndarray, roof: bool,
             backward: bool) -> None:
        pg = self._pygame
        if roof:
            pg.draw.polygon(surface, tuple(int(0.7 * ch) for ch in color), list(zip(u[:4].tolist(), v[:4].tolist())))
        left, right, top, bottom, ground = float(u[4]), float(u[5]), float(v[4]), float(v[5]), float(v[6])
        width, height = right - left, bottom - top
        wheel_w, wheel_h = max(1.0, 0.18 * width), max(1.0, ground - bottom)
        dark = (25, 25, 25)
        pg.draw.rect(surface, dark, (left + 0.04 * width, bottom, wheel_w, wheel_h))
        pg.draw.rect(surface, dark, (right - 0.04 * width - wheel_w, bottom, wheel_w, wheel_h))
        pg.draw.rect(surface, color, (left, top, width, height))
        pg.draw.rect(surface, (40, 50, 65), (left + 0.12 * width, top + 0.08 * height, 0.76 * width, 0.38 * height))
        lamp = (250, 250, 210) if backward else (200, 20, 20)
        lamp_w, lamp_h = max(1.0, 0.14 * width), max(1.0, 0.12 * height)
        pg.draw.rect(surface, lamp, (left + 0.03 * width, top + 0.55 * height, lamp_w, lamp_h))
        pg.draw.rect(surface, lamp, (right - 0.03 * width - lamp_w, top + 0.55 * height, lamp_w, lamp_h))

    def _world(self, surface: Any, camera: Camera, scene: SceneState) -> None:
        width, height = surface.get_size()
        surface.fill(_SKY)
        horizon = int(camera.horizon_v_px)
        self._pygame.draw.rect(surface, _VERGE, (0, horizon, width, height - horizon))
        self._road(surface, camera, scene)
        self._vehicles(surface, camera, scene)

    def draw(self, surface: Any, scene: SceneState, status: tuple[str, ...] = ()) -> None:
        """Draw one frame of ``scene`` onto ``surface`` (of the spec's size).

        Args:
            surface: a pygame surface, e.g. the display.
            scene: what to draw.
            status: lines shown at the top left (mode, pause, messages).
        """
        spec, pg = self.spec, self._pygame
        self._world(surface, driver_camera(scene, spec), scene)
        dash_top = int(0.86 * spec.height_px)
        pg.draw.rect(surface, (30, 30, 34), (0, dash_top, spec.width_px, spec.height_px - dash_top))
        kmh = scene.ego.speed_mps * 3.6
        self._text(surface, f"{kmh:5.0f} km/h", (int(0.42 * spec.width_px), dash_top + 6), big=True)
        left, top, w, h = spec.mirror_rect
        self._world(self._mirror, mirror_camera(scene, spec), scene)
        surface.blit(self._mirror, (left, top))
        pg.draw.rect(surface, (20, 20, 20), (left - 3, top - 3, w + 6, h + 6), 3)
        for i, line in enumerate(status):
            self._text(surface, line, (10, 10 + i * (self._font.get_linesize() + 2)))
