"""The two ways ``hwp drive`` runs a :class:`~experiments.studies.drive.session.DriveLoop`.

:func:`run_window` opens a pygame window, reads events, advances the physics by the wall
clock, draws the driver's-eye (or top-down) view and sleeps until the next physics step is
due, so one frame is shown per 50 Hz step when drawing keeps up. :func:`run_headless`
runs a virtual participant without a window, on simulated time (or paced to the wall clock
with ``--realtime``).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any

from hwp_env.errors import ConfigError
from hwp_env.io import atomic_path
from hwp_env.driver_view import CameraSpec, DriverView

__all__ = ["HIDDEN_DRIVERS", "check_display", "run_window", "run_headless", "status_lines"]

#: SDL video drivers that show nothing; SDL falls back to them without a display, and a
#: person's drive would then "complete" unseen. Only an explicit ``SDL_VIDEODRIVER`` selects one.
HIDDEN_DRIVERS = ("offscreen", "dummy")
_NO_WINDOW = "run on a desktop (or Xvfb) with DISPLAY set, or drive the virtual participant with --headless"


def status_lines(loop: Any) -> tuple[str, ...]:
    """What the window shows at the top left: who drives, pause, messages."""
    t = loop.steps * loop.dt
    lines = [f"t = {t:6.1f} s"]
    if loop.pilot is not None:
        lines.append("PILOT drives: steer or press a pedal to take over" if loop.pilot_engaged
                     else "YOU drive: Enter (or the pilot button) hands back to the pilot")
    if loop.paused:
        lines.append("PAUSED: Space resumes, Esc ends the drive")
    if loop.message:
        lines.append(loop.message)
    return tuple(lines)


def check_display() -> None:
    """Refuse to start a person's drive where no window can be shown (called before anything is written).

    Raises:
        ConfigError: No display (Linux without ``DISPLAY``/``WAYLAND_DISPLAY``), a display SDL
            cannot open, or SDL fell back to a driver that shows nothing.
    """
    chosen = os.environ.get("SDL_VIDEODRIVER", "").strip().lower()
    if sys.platform.startswith("linux") and not chosen and not (os.environ.get("DISPLAY")
                                                                or os.environ.get("WAYLAND_DISPLAY")):
        raise ConfigError(f"cannot open a window: no display (DISPLAY and WAYLAND_DISPLAY are not set); {_NO_WINDOW}")
    import pygame

    try:
        pygame.display.init()
    except pygame.error as exc:
        raise ConfigError(f"cannot open a window ({exc}); {_NO_WINDOW}") from None
    driver = pygame.display.get_driver()
    if driver in HIDDEN_DRIVERS and chosen != driver:
        pygame.display.quit()
        raise ConfigError(f"cannot open a window: SDL found no display and fell back to its {driver} driver, which "
                          f"shows nothing; {_NO_WINDOW} (or set SDL_VIDEODRIVER={driver} to mean it)")


def _announce(env: Any) -> None:
    print(f"hwp drive: driving; log {env.episode_path} (checkpointed every {env.checkpoint_interval_s:g} s)", flush=True)


def run_headless(loop: Any, env: Any, realtime: bool) -> list[Path]:
    """Drive without a window until the loop finishes; returns no screenshots."""
    _announce(env)
    if realtime:
        start = time.perf_counter()
        loop.advance(start)
        while not loop.finished:
            loop.advance(time.perf_counter())
            time.sleep(max(loop.seconds_to_next_step(time.perf_counter()), 0.0))
    else:
        now = 0.0
        loop.advance(now)
        while not loop.finished:
            now += loop.dt
            loop.advance(now)
    return []


class _TopDown:
    """highway-env's top-down view, scaled to the window width."""

    def __init__(self, env: Any, size: tuple[int, int]) -> None:
        import pygame

        self.env, self.size, self.pg = env, size, pygame
        self.font = pygame.font.Font(None, 32)

    def draw(self, surface: Any, scene: Any, status: tuple[str, ...]) -> None:
        pg = self.pg
        frame = self.env.render()
        image = pg.surfarray.make_surface(frame.swapaxes(0, 1))
        w = self.size[0]
        h = int(image.get_height() * w / image.get_width())
        surface.fill((20, 20, 20))
        surface.blit(pg.transform.scale(image, (w, h)), (0, (self.size[1] - h) // 2))
        for i, line in enumerate(status + (f"{scene.ego.speed_mps * 3.6:.0f} km/h",)):
            surface.blit(self.font.render(line, True, (255, 255, 255)), (10, 10 + 28 * i))


def run_window(loop: Any, env: Any, args: Any, out: Path) -> list[Path]:
    """Drive in a window until the loop finishes; returns the screenshots written."""
    import pygame

    size = (args.width, args.height)
    try:
        pygame.display.init()
        screen = pygame.display.set_mode(size)
    except pygame.error as exc:
        raise ConfigError(f"cannot open a window ({exc}); {_NO_WINDOW}") from None
    pygame.font.init()
    pygame.joystick.init()
    pygame.display.set_caption(f"hwp drive: participant {args.participant}, session {args.session}")
    spec = CameraSpec(width_px=size[0], height_px=size[1], horizontal_fov_deg=args.fov_deg)
    view = DriverView(spec) if args.view == "driver" \
        else _TopDown(env, size)
    shots, pending = [], sorted(args.screenshot_at_s)
    previous = None
    _announce(env)
    try:
        while not loop.finished:
            for event in pygame.event.get():
                loop.handle(event)
            steps = loop.advance(time.perf_counter())
            scene = env.unwrapped.scene()
            view.draw(screen, scene, status_lines(loop))
            pygame.display.flip()
            now = time.perf_counter()
            loop.frame_shown(now, steps, previous)
            previous = None if loop.paused else now
            while pending and scene.time_s >= pending[0] - 1e-9:
                pending.pop(0)
                shots.append(_screenshot(screen, out / f"screenshot-{scene.time_s:08.2f}s.png"))
            wait = 1.0 / 30.0 if loop.paused else loop.seconds_to_next_step(time.perf_counter())
            if wait > 0:
                time.sleep(wait)
    finally:
        pygame.display.quit()
    return shots


def _screenshot(screen: Any, path: Path) -> Path:
    import pygame

    with atomic_path(path, suffix=".png") as tmp:
        pygame.image.save(screen, str(tmp))
    return path
