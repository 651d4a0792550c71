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
