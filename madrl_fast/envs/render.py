"""Small numpy rasteriser for env frames (no display or extra dependency needed)."""

from __future__ import annotations

import numpy as np

BLACK = (0, 0, 0)
WHITE = (255, 255, 255)
RED = (230, 40, 40)
BLUE = (40, 90, 240)
ORANGE = (255, 165, 0)


def fill_disc(frame: np.ndarray, cx: float, cy: float, radius: float, color) -> None:
    """Paints a filled disc centred at pixel (cx, cy) (column, row)."""
    h, w, _ = frame.shape
    r0, r1 = max(int(cy - radius), 0), min(int(cy + radius) + 1, h)
    c0, c1 = max(int(cx - radius), 0), min(int(cx + radius) + 1, w)
    rows, cols = np.ogrid[r0:r1, c0:c1]
    inside = (cols + 0.5 - cx) ** 2 + (rows + 0.5 - cy) ** 2 <= radius**2
    frame[r0:r1, c0:c1][inside] = color


def blend_rect(frame: np.ndarray, r0: int, r1: int, c0: int, c1: int, color, alpha: float) -> None:
    """Alpha-blends a colour over the clipped pixel rectangle [r0, r1) x [c0, c1)."""
    h, w, _ = frame.shape
    r0, r1, c0, c1 = max(r0, 0), min(r1, h), max(c0, 0), min(c1, w)
    if r0 < r1 and c0 < c1:
        patch = frame[r0:r1, c0:c1].astype(np.float32)
        frame[r0:r1, c0:c1] = (1 - alpha) * patch + alpha * np.asarray(color, np.float32)


def draw_segment(frame: np.ndarray, x0: float, y0: float, x1: float, y1: float, color) -> None:
    """A 1-pixel line between two pixel positions (column, row), clipped to the frame."""
    h, w, _ = frame.shape
    n = int(max(abs(x1 - x0), abs(y1 - y0))) + 1
    cols = np.linspace(x0, x1, n).astype(int)
    rows = np.linspace(y0, y1, n).astype(int)
    keep = (cols >= 0) & (cols < w) & (rows >= 0) & (rows < h)
    frame[rows[keep], cols[keep]] = color


def waterworld_frame(
    state,
    radius: float,
    obstacle_radius: float,
    n_sensors: int,
    sensor_range: float,
    size: int = 400,
) -> np.ndarray:
    """White arena: teal obstacle, each pursuer's sensor rays (grey) and disc (blue), food green,
    poison red.  y grows upwards."""
    frame = np.full((size, size, 3), 255, np.uint8)

    def px(x: float, y: float) -> tuple[float, float]:
        return x * size, (1.0 - y) * size

    fill_disc(frame, *px(*state.obstacle), obstacle_radius * size, (60, 150, 150))
    angles = 2 * np.pi * np.arange(n_sensors) / n_sensors
    for x, y in state.pursuer_pos:
        for a in angles:
            end = px(x + sensor_range * np.cos(a), y + sensor_range * np.sin(a))
            draw_segment(frame, *px(x, y), *end, (170, 170, 170))
    for group, r, color in (
        (state.food_pos, 2 * radius, (40, 170, 40)),
        (state.poison_pos, 0.75 * radius, (220, 40, 40)),
        (state.pursuer_pos, radius, BLUE),
    ):
        for x, y in group:
            fill_disc(frame, *px(x, y), max(r * size, 1.5), color)
    return frame


def waterworld_v4_frame(
    state,
    radius: float,
    obstacle_radius: float,
    n_sensors: int,
    sensor_range: float,
    size: int = 750,
) -> np.ndarray:
    """waterworld_v4's picture (750 x 750, y up): each pursuer's black sensor rays and its
    purple-blue disc, food green, poison red, then the grey-teal obstacle on top."""
    frame = np.full((size, size, 3), 255, np.uint8)

    def px(x: float, y: float) -> tuple[float, float]:
        return x * size, (1.0 - y) * size

    angles = 2 * np.pi * np.arange(n_sensors) / n_sensors
    for x, y in state.pursuer_pos:
        for a in angles:
            end = px(x + sensor_range * np.cos(a), y + sensor_range * np.sin(a))
            draw_segment(frame, *px(x, y), *end, BLACK)
        fill_disc(frame, *px(x, y), radius * size, (101, 104, 249))
    for group, r, color in (
        (state.food_pos, 2 * radius, (145, 250, 116)),
        (state.poison_pos, 0.75 * radius, (238, 116, 106)),
    ):
        for x, y in group:
            fill_disc(frame, *px(x, y), max(r * size, 1.5), color)
    fill_disc(frame, *px(*state.obstacle), obstacle_radius * size, (120, 176, 178))
    return frame


def pursuit_frame(
    obstacles: np.ndarray,
    pursuer_xy: np.ndarray,
    evader_xy: np.ndarray,
    obs_range: int,
    cell_px: int = 16,
) -> np.ndarray:
    """Grid frame: black free cells, white obstacles, a translucent orange observation window
    per pursuer, evaders as blue and pursuers as red discs.  x grows rightwards and y upwards."""
    xs, ys = obstacles.shape
    frame = np.zeros((ys * cell_px, xs * cell_px, 3), np.uint8)
    # Row 0 of the image is the top of the map (largest y).
    cells = np.repeat(np.repeat(obstacles.T[::-1] != 0, cell_px, 0), cell_px, 1)
    frame[cells] = WHITE
    half = obs_range // 2
    for x, y in pursuer_xy:
        top = (ys - 1 - (y + half)) * cell_px
        blend_rect(
            frame,
            top,
            top + obs_range * cell_px,
            (x - half) * cell_px,
            (x - half + obs_range) * cell_px,
            ORANGE,
            0.25,
        )
    for group, color in ((evader_xy, BLUE), (pursuer_xy, RED)):
        for x, y in group:
            fill_disc(frame, (x + 0.5) * cell_px, (ys - 1 - y + 0.5) * cell_px, cell_px / 3, color)
    return frame


def fill_convex(frame: np.ndarray, points: np.ndarray, color) -> None:
    """Fills a convex polygon given as (k, 2) pixel positions (column, row), any winding."""
    h, w, _ = frame.shape
    c0, c1 = max(int(points[:, 0].min()), 0), min(int(points[:, 0].max()) + 1, w)
    r0, r1 = max(int(points[:, 1].min()), 0), min(int(points[:, 1].max()) + 1, h)
    if c0 >= c1 or r0 >= r1:
        return
    rows, cols = np.mgrid[r0:r1, c0:c1]
    px, py = cols + 0.5, rows + 0.5
    edges = np.roll(points, -1, axis=0) - points
    # Inside = on the same side of every edge (the sign of the cross product never flips).
    cross = [ex * (py - y) - ey * (px - x) for (x, y), (ex, ey) in zip(points, edges, strict=True)]
    cross = np.stack(cross)
    inside = (cross >= 0).all(0) | (cross <= 0).all(0)
    frame[r0:r1, c0:c1][inside] = color


# Multi-Walker body outlines in metres (spec 3.2), in each body's own frame.
_HULL = np.array([(-30, 9), (6, 9), (34, 1), (34, -8), (-30, -8)]) / 30.0
_LEG_H, _LEG_W = 34 / 30, 8 / 30
_TERRAIN_STEP = 14 / 30
_LIDAR_RANGE = 160 / 30
SKY = (215, 230, 255)
GRASS = (90, 170, 80)
HULL = (130, 60, 220)
LEG = (170, 120, 240)
PACKAGE = (150, 110, 60)


def _box(half_w: float, half_h: float) -> np.ndarray:
    return np.array([(-half_w, -half_h), (half_w, -half_h), (half_w, half_h), (-half_w, half_h)])


def multiwalker_frame(state, ray: int = 0, width: int = 600, height: int = 400) -> np.ndarray:
    """Sky, terrain filled down to y = 0, package, walkers (removed ones are skipped) and lidar
    ray ``ray`` of every walker in red, with the camera following the walkers (spec 3.11)."""
    n = len(state.hulls)
    live = ~np.asarray(state.removed, bool)
    xs = state.hulls[live, 0] if live.any() else state.package[:1]
    view_w = 20.0 * (n / 1.75) * 0.75  # metres across the frame
    scale = width / view_w  # pixels per metre
    left = xs.mean() - 20.0 / 5 - (n - 1) * 10 * _TERRAIN_STEP
    frame = np.empty((height, width, 3), np.uint8)
    frame[:] = SKY

    def px(points: np.ndarray) -> np.ndarray:
        points = np.atleast_2d(points)
        return np.stack([(points[:, 0] - left) * scale, height - points[:, 1] * scale], axis=1)

    def pose(shape: np.ndarray, x: float, y: float, angle: float) -> np.ndarray:
        c, s = np.cos(angle), np.sin(angle)
        return px(shape @ np.array([[c, s], [-s, c]]) + (x, y))

    cols = left + (np.arange(width) + 0.5) / scale
    ground = np.interp(cols, state.terrain[:, 0], state.terrain[:, 1])
    rows = height - ground * scale
    frame[np.arange(height)[:, None] >= rows[None, :]] = GRASS
    flag = px(np.array([[3 * _TERRAIN_STEP, state.terrain[3, 1]]]))[0]
    draw_segment(frame, flag[0], flag[1], flag[0], flag[1] - 50, BLACK)
    package = _box(120 / 30 * n / 1.75, 5 / 30)
    fill_convex(frame, pose(package, *state.package), PACKAGE)
    angles = 1.5 * ray / 10
    for i in np.flatnonzero(live):
        for part, half_w in zip(range(4), (_LEG_W / 2, 0.4 * _LEG_W) * 2, strict=True):
            fill_convex(frame, pose(_box(half_w, _LEG_H / 2), *state.legs[i, part]), LEG)
        fill_convex(frame, pose(_HULL, *state.hulls[i]), HULL)
        x, y = state.hulls[i, :2]
        reach = state.lidar[i, ray] * _LIDAR_RANGE
        end = px(np.array([[x + np.sin(angles) * reach, y - np.cos(angles) * reach]]))[0]
        start = px(np.array([[x, y]]))[0]
        draw_segment(frame, start[0], start[1], end[0], end[1], RED)
    return frame


class HumanWindow:
    """A pygame window that shows each frame given to :meth:`show` (``render_mode="human"``).

    The window opens on the first frame and takes the frame's size.  Where no display exists
    (pygame cannot open a window), one warning says so and frames are dropped from then on;
    pygame itself is imported only here (``pip install pygame-ce``, the ``watch`` extra).
    """

    def __init__(self, title: str, fps: float) -> None:
        try:
            import pygame
        except ImportError as exc:
            raise RuntimeError(
                "render_mode='human' needs pygame (pip install pygame-ce, or madrl_fast[watch])"
            ) from exc
        self._pygame, self.title, self.period = pygame, title, 1.0 / fps
        self._screen = None
        self._next = 0.0
        self.available = True

    def show(self, frame: np.ndarray) -> None:
        """Draws ``frame`` (H, W, 3) uint8 and keeps the window responsive, at most ``fps``
        frames a second."""
        if not self.available:
            return
        pg = self._pygame
        try:
            if self._screen is None:
                pg.display.init()
                pg.display.set_caption(self.title)
                self._screen = pg.display.set_mode((frame.shape[1], frame.shape[0]))
            pg.event.pump()
            self._screen.blit(pg.surfarray.make_surface(np.swapaxes(frame, 0, 1)), (0, 0))
            pg.display.flip()
            import time

            now = time.perf_counter()
            time.sleep(max(0.0, self._next - now))  # at most render_fps frames a second
            self._next = max(now, self._next) + self.period
        except pg.error as exc:
            import warnings

            warnings.warn(f"render_mode='human' shows nothing: no display ({exc})", stacklevel=3)
            self.available = False
            self._screen = None

    def close(self) -> None:
        if self._screen is not None:
            self._pygame.display.quit()
            self._screen = None
