"""The screen layout of the driving view: rectangles of the screen and the gaze AOI each one is.

A layout is a TOML file (format ``hwp.aoi_layout/1``, ``docs/recordings.md``): the screen
size in pixels and an ordered list of regions (name, AOI of :data:`hwp_env.logs.GAZE_AOIS`,
x and y extents as fractions of the screen from the top-left corner). The default layout
(``hwp_env/data/aoi-layout.toml``: front view, three mirrors, instrument panel, lane
markers) is what a driving view draws and what eye-tracker coordinates are mapped with
(:meth:`AoiLayout.aoi_codes`); a view can write its own with :meth:`AoiLayout.to_toml`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from hwp_env.errors import ConfigError
from hwp_env.logs import GAZE_AOIS

__all__ = ["AOI_LAYOUT_FORMAT", "AoiLayout", "Region", "default_layout", "load_layout"]

AOI_LAYOUT_FORMAT = "hwp.aoi_layout/1"
_DOC = "docs/recordings.md"


@dataclass(frozen=True)
class Region:
    """A screen rectangle ``x0 <= x < x1``, ``y0 <= y < y1`` (fractions of the screen) and its AOI."""

    name: str
    aoi: str
    x: tuple[float, float]
    y: tuple[float, float]


@dataclass(frozen=True)
class AoiLayout:
    """The screen size [px] and the regions, first match wins; no region means ``other``."""

    width_px: int
    height_px: int
    regions: tuple[Region, ...]

    def aoi_codes(self, x: np.ndarray, y: np.ndarray, *, pixels: bool = True) -> np.ndarray:
        """The AOI code (index into ``GAZE_AOIS``) of every gaze point.

        Args:
            x, y: gaze coordinates, in pixels of this screen (``pixels``) or as fractions.
        """
        u = np.asarray(x, dtype=float) / (self.width_px if pixels else 1.0)
        v = np.asarray(y, dtype=float) / (self.height_px if pixels else 1.0)
        codes = np.full(u.shape, GAZE_AOIS.index("other"), dtype=np.int16)
        unset = np.ones(u.shape, dtype=bool)
        for region in self.regions:
            inside = unset & (u >= region.x[0]) & (u < region.x[1]) & (v >= region.y[0]) & (v < region.y[1])
            codes[inside] = GAZE_AOIS.index(region.aoi)
            unset &= ~inside
        return codes

    def region_aoi(self, name: str) -> str | None:
        """The AOI of the region called ``name``, ``None`` if there is none."""
        return next((r.aoi for r in self.regions if r.name == name), None)

    def to_toml(self) -> str:
        """This layout as TOML text that :func:`load_layout` reads back."""
        lines = [f'format = "{AOI_LAYOUT_FORMAT}"', "", "[screen]", f"width_px = {self.width_px}",
                 f"height_px = {self.height_px}"]
        for r in self.regions:
            lines += ["", "[[regions]]", f'name = "{r.name}"', f'aoi = "{r.aoi}"', f"x = [{r.x[0]!r}, {r.x[1]!r}]",
                      f"y = [{r.y[0]!r}, {r.y[1]!r}]"]
        return "\n".join(lines) + "\n"


def _toml(text: str, where: str) -> dict[str, Any]:
    try:
        import tomllib
    except ImportError:  # Python 3.10
        raise ConfigError("screen layouts are TOML, read with tomllib, which needs Python 3.11 or newer") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"{where}: not a readable TOML screen layout ({err})") from None


def _extent(value: Any, where: str, axis: str) -> tuple[float, float]:
    ok = isinstance(value, list) and len(value) == 2 and all(isinstance(v, (int, float)) for v in value)
    if not ok or not 0.0 <= value[0] < value[1] <= 1.0:
        raise ConfigError(f"{where}: {axis} = {value!r} must be [low, high] fractions of the screen with "
                          f"0 <= low < high <= 1 (see {_DOC})")
    return float(value[0]), float(value[1])


def _parse(document: dict[str, Any], where: str) -> AoiLayout:
    if document.get("format") != AOI_LAYOUT_FORMAT:
        raise ConfigError(f"{where}: format = {document.get('format')!r}, expected {AOI_LAYOUT_FORMAT!r} (see {_DOC})")
    screen = document.get("screen", {})
    size = [screen.get(k) for k in ("width_px", "height_px")]
    if not all(isinstance(s, int) and s > 0 for s in size):
        raise ConfigError(f"{where}: [screen] needs positive integers width_px and height_px, got {size}")
    regions = []
    for i, raw in enumerate(document.get("regions", [])):
        at = f"{where}: regions[{i}]"
        if raw.get("aoi") not in GAZE_AOIS:
            raise ConfigError(f"{at}: aoi = {raw.get('aoi')!r} is not one of {', '.join(GAZE_AOIS)}")
        if not isinstance(raw.get("name"), str) or not raw["name"]:
            raise ConfigError(f"{at}: every region needs a name")
        regions.append(Region(raw["name"], raw["aoi"], _extent(raw.get("x"), at, "x"), _extent(raw.get("y"), at, "y")))
    if not regions:
        raise ConfigError(f"{where}: no [[regions]]; a layout needs at least one (see {_DOC})")
    return AoiLayout(int(size[0]), int(size[1]), tuple(regions))


def load_layout(path: str | os.PathLike[str]) -> AoiLayout:
    """Read and check a layout TOML file.

    Raises:
        ConfigError: a missing or malformed file, an unknown AOI or an extent outside the screen.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"screen layout {path} does not exist; check the path") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"{path}: not a readable TOML screen layout ({err})") from None
    return _parse(_toml(text, str(path)), str(path))


def default_layout() -> AoiLayout:
    """The layout in ``hwp_env/data/aoi-layout.toml``."""
    text = resources.files("hwp_env").joinpath("data/aoi-layout.toml").read_text(encoding="utf-8")
    return _parse(_toml(text, "hwp_env/data/aoi-layout.toml"), "hwp_env/data/aoi-layout.toml")
