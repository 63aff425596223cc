"""Numpy rasteriser for the Mountain Car landscape (no pygame, no matplotlib).

The picture shows the landscape ``height(x)`` of :mod:`rxspike.mountain_car.physics` over
``x`` in ``[-2, 2]``, the goal flag, optional planned positions as small dots, and the car as a
filled disc resting on the surface at ``(x, height(x))``.

Layout (``width`` x ``height`` pixels, default 600 x 400): ``x`` in ``[X_MIN, X_MAX]`` maps
linearly onto the columns ``[MARGIN, width - 1 - MARGIN]``; the landscape height is exaggerated
vertically so that its range ``[min height, max height]`` fills the rows between
``TOP_FRACTION * height`` and ``height - 1 - MARGIN`` (row 0 is the top of the image). Positions
outside ``[X_MIN, X_MAX]`` are drawn only as far as they fall inside the image.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache

import numpy as np

from rxspike.mountain_car.physics import height as landscape_height

__all__ = [
    "CAR_COLOR",
    "CAR_RADIUS",
    "MARGIN",
    "PLAN_COLOR",
    "X_MAX",
    "X_MIN",
    "render_frame",
    "world_to_pixel",
]

X_MIN = -2.0
"""Left end of the drawn landscape (position units)."""
X_MAX = 2.0
"""Right end of the drawn landscape (position units)."""
MARGIN = 20
"""Pixels between the drawn x range and the left/right/bottom image borders."""
TOP_FRACTION = 0.25
"""Fraction of the image height left above the highest point of the landscape (for the flag)."""
CAR_RADIUS = 10
"""Radius of the car disc in pixels."""

SKY_COLOR = (225, 238, 250)
GROUND_COLOR = (170, 140, 95)
CURVE_COLOR = (60, 45, 30)
CAR_COLOR = (210, 30, 30)
"""RGB colour of the car; no other element uses it, so a test can find the car by colour."""
POLE_COLOR = (20, 20, 20)
FLAG_COLOR = (240, 200, 20)
PLAN_COLOR = (30, 80, 220)
"""RGB colour of the planned-trajectory dots."""

_H_MIN = float(landscape_height(-0.5))  # the valley floor, the landscape's minimum
_H_MAX = float(max(landscape_height(X_MIN), landscape_height(X_MAX)))


def _check_size(width: int, height: int) -> None:
    if int(width) != width or int(height) != height or width < 4 * MARGIN or height < 4 * MARGIN:
        raise ValueError(
            f"render size must be integers of at least {4 * MARGIN} pixels, "
            f"got width={width!r}, height={height!r}"
        )


def world_to_pixel(
    x: np.ndarray | float, y: np.ndarray | float, width: int = 600, height: int = 400
) -> tuple[np.ndarray, np.ndarray]:
    """Map a world point (position ``x``, landscape height ``y``) to (column, row) pixel floats.

    Row 0 is the top of the image; see the module docstring for the layout.
    """
    _check_size(width, height)
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    col = MARGIN + (x - X_MIN) / (X_MAX - X_MIN) * (width - 1 - 2 * MARGIN)
    top = TOP_FRACTION * height
    bottom = height - 1 - MARGIN
    row = bottom - (y - _H_MIN) / (_H_MAX - _H_MIN) * (bottom - top)
    return col, row


def _fill_disc(
    img: np.ndarray, col: float, row: float, radius: float, color: tuple[int, int, int]
) -> None:
    """Paint the pixels whose centres lie within ``radius`` of (col, row); clipped to the image."""
    h, w = img.shape[:2]
    r0, r1 = max(int(np.floor(row - radius)), 0), min(int(np.ceil(row + radius)) + 1, h)
    c0, c1 = max(int(np.floor(col - radius)), 0), min(int(np.ceil(col + radius)) + 1, w)
    if r0 >= r1 or c0 >= c1:
        return
    rr, cc = np.mgrid[r0:r1, c0:c1]
    mask = (rr - row) ** 2 + (cc - col) ** 2 <= radius**2
    img[r0:r1, c0:c1][mask] = color


@lru_cache(maxsize=4)
def _background(width: int, height: int) -> np.ndarray:
    """Sky, ground and the landscape curve; cached per size (callers copy it)."""
    img = np.empty((height, width, 3), dtype=np.uint8)
    img[:] = SKY_COLOR
    cols = np.arange(width)
    xs = X_MIN + (cols - MARGIN) / (width - 1 - 2 * MARGIN) * (X_MAX - X_MIN)
    _, surface = world_to_pixel(xs, landscape_height(xs), width, height)
    rows = np.arange(height)[:, None]
    img[rows > surface[None, :]] = GROUND_COLOR
    img[np.abs(rows - surface[None, :]) <= 1.5] = CURVE_COLOR
    img.setflags(write=False)
    return img


def _draw_flag(img: np.ndarray, goal: float) -> None:
    h, w = img.shape[:2]
    x, y = world_to_pixel(goal, landscape_height(goal), w, h)
    col, base = round(float(x)), round(float(y))
    pole_top = max(base - 50, 0)
    if 0 <= col < w:
        img[pole_top : max(base, 0), max(col - 1, 0) : col + 1] = POLE_COLOR
    for i in range(15):  # a right-pointing triangle hanging from the top of the pole
        r = pole_top + i
        half = min(i, 14 - i)
        c0, c1 = max(col + 1, 0), min(col + 2 + 2 * half, w)
        if 0 <= r < h and c0 < c1:
            img[r, c0:c1] = FLAG_COLOR


def render_frame(
    position: float,
    *,
    goal: float | None = 0.5,
    plan: Sequence[float] | np.ndarray | None = None,
    width: int = 600,
    height: int = 400,
) -> np.ndarray:
    """Draw one frame: landscape, goal flag, planned positions and the car.

    Args:
        position: the car's position x (position units).
        goal: position of the goal flag, or None for no flag.
        plan: planned future positions (any length), drawn as small dots on the landscape.
        width: image width in pixels.
        height: image height in pixels.

    Returns:
        RGB image, shape ``(height, width, 3)``, dtype uint8.
    """
    _check_size(width, height)
    if not np.isfinite(position):
        raise ValueError(f"render_frame: position must be finite, got {position!r}")
    img: np.ndarray = _background(int(width), int(height)).copy()
    if goal is not None:
        if not np.isfinite(goal):
            raise ValueError(f"render_frame: goal must be finite, got {goal!r}")
        _draw_flag(img, float(goal))
    if plan is not None:
        xs = np.asarray(plan, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(xs)):
            raise ValueError("render_frame: plan must contain only finite positions")
        cols, rows = world_to_pixel(xs, landscape_height(xs), width, height)
        for c, r in zip(cols, rows, strict=True):
            _fill_disc(img, float(c), float(r) - 4.0, 3.0, PLAN_COLOR)
    col, row = world_to_pixel(position, landscape_height(position), width, height)
    _fill_disc(img, float(col), float(row) - CAR_RADIUS, CAR_RADIUS, CAR_COLOR)
    return img
