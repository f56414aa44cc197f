"""Drawing races: RGB frames with Pillow, a matplotlib window, GIF/MP4 files with imageio.

Frames are drawn with Pillow's ``ImageDraw`` (no anti-aliasing; about 1.3 ms a frame on the
L track at 800 px, where redrawing a matplotlib Agg canvas takes about 35 ms): the track surface, its boundaries and dashed centre
line are drawn once into a background image; each frame adds the cars as oriented boxes
(a darker nose marks the front) and optional predicted trajectories as polylines.
World coordinates are metres, +Y up on screen.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw

from ..racing.track import Track

__all__ = ["Renderer", "save_episode", "CAR_COLORS"]

BACKGROUND = (34, 110, 50)
SURFACE = (90, 90, 96)
BOUNDARY = (245, 245, 245)
CENTERLINE = (200, 190, 80)
#: Car colours by index (cycled): red, blue, orange, violet, cyan, yellow.
CAR_COLORS = ((220, 40, 40), (40, 100, 230), (245, 150, 20), (150, 60, 200), (20, 200, 200), (240, 220, 30))


class Renderer:
    """Draws a :class:`Track` with cars on it.

    Args:
        track: the track.
        width_px: image width (px); the height follows the track's aspect ratio, within
            ``[width_px / 5, width_px]``.
        margin: world margin around the track (m).
    """

    def __init__(self, track: Track, width_px: int = 800, margin: float = 0.3):
        if int(width_px) < 64:
            raise ValueError(f"width_px must be at least 64, got {width_px}")
        self.track = track
        left, right = track.boundaries(ds=0.02)
        pts = np.vstack([left, right])
        lo, hi = pts.min(axis=0) - margin, pts.max(axis=0) + margin
        span = hi - lo
        width = int(width_px)
        height = int(np.clip(round(width * span[1] / span[0]), width // 5, width))
        self.size = (width, height)
        self.scale = min(width / span[0], height / span[1])  # px per m
        self._origin = (lo + hi) / 2 - np.array([width, height]) / (2 * self.scale)
        self._window = None
        self.background = self._draw_background(left, right)

    def __getstate__(self):
        """Pickle without the matplotlib window."""
        return {**self.__dict__, "_window": None}

    def to_pixels(self, xy) -> np.ndarray:
        """World points ``(..., 2)`` (m) -> pixel coordinates ``(..., 2)`` (column, row)."""
        xy = np.asarray(xy, dtype=float)
        px = (xy - self._origin) * self.scale
        return np.stack([px[..., 0], self.size[1] - px[..., 1]], axis=-1)

    def _draw_background(self, left, right) -> Image.Image:
        img = Image.new("RGB", self.size, BACKGROUND)
        draw = ImageDraw.Draw(img)
        pl, pr = self.to_pixels(left), self.to_pixels(right)
        for k in range(len(pl) - 1):
            quad = [tuple(pl[k]), tuple(pl[k + 1]), tuple(pr[k + 1]), tuple(pr[k])]
            draw.polygon(quad, fill=SURFACE, outline=SURFACE)
        line_px = max(1, int(round(0.02 * self.scale)))
        draw.line([tuple(p) for p in pl], fill=BOUNDARY, width=line_px)
        draw.line([tuple(p) for p in pr], fill=BOUNDARY, width=line_px)
        s = self.track.sample_s(0.02)
        x, y = self.track.centerline(s)
        centre = self.to_pixels(np.column_stack([x, y]))
        dash = 10  # samples: 0.2 m dashes
        for k in range(0, len(centre) - dash, 2 * dash):
            draw.line([tuple(p) for p in centre[k:k + dash + 1]], fill=CENTERLINE, width=1)
        return img

    @staticmethod
    def box_corners(x: float, y: float, psi: float, length: float, width: float) -> np.ndarray:
        """Corners ``(4, 2)`` (m) of a ``length x width`` box centred at ``(x, y)`` with heading ``psi``."""
        c, s = np.cos(psi), np.sin(psi)
        local = np.array([[1, 1], [1, -1], [-1, -1], [-1, 1]]) * [length / 2, width / 2]
        return np.array([x, y]) + local @ np.array([[c, s], [-s, c]])

    def frame(self, poses, sizes, plans=None, colors=CAR_COLORS) -> np.ndarray:
        """An RGB frame ``(height, width, 3)`` uint8.

        Args:
            poses: ``[(X, Y, psi), ...]`` per car (m, m, rad).
            sizes: ``[(length, width), ...]`` per car (m).
            plans: optional ``{car index: (N, 2) xy array}`` drawn as polylines with dots.
            colors: RGB per car index (cycled).
        """
        img = self.background.copy()
        draw = ImageDraw.Draw(img)
        for i, xy in (plans or {}).items():
            color = colors[i % len(colors)]
            pts = [tuple(p) for p in self.to_pixels(xy)]
            if len(pts) > 1:
                draw.line(pts, fill=color, width=2)
            for px, py in pts:
                draw.ellipse([px - 2, py - 2, px + 2, py + 2], fill=color)
        for i, ((x, y, psi), (length, width)) in enumerate(zip(poses, sizes)):
            color = colors[i % len(colors)]
            corners = self.box_corners(x, y, psi, length, width)
            draw.polygon([tuple(p) for p in self.to_pixels(corners)], fill=color, outline=(0, 0, 0))
            nose = self.box_corners(x + 0.375 * length * np.cos(psi), y + 0.375 * length * np.sin(psi), psi,
                                    0.25 * length, width)
            draw.polygon([tuple(p) for p in self.to_pixels(nose)], fill=tuple(int(0.5 * c) for c in color))
        return np.asarray(img)

    def show(self, frame: np.ndarray) -> None:
        """Show a frame in a matplotlib window (the ``human`` render mode)."""
        import matplotlib.pyplot as plt

        if self._window is None or not plt.fignum_exists(self._window[0].number):
            fig, ax = plt.subplots(figsize=(self.size[0] / 100, self.size[1] / 100), dpi=100)
            ax.set_axis_off()
            fig.subplots_adjust(0, 0, 1, 1)
            self._window = (fig, ax.imshow(frame))
            plt.show(block=False)
        fig, image = self._window
        image.set_data(frame)
        fig.canvas.draw_idle()
        fig.canvas.flush_events()

    def close(self) -> None:
        """Close the window, if any."""
        if self._window is not None:
            import matplotlib.pyplot as plt

            plt.close(self._window[0])
            self._window = None


def save_episode(frames, path, fps: float = 10) -> Path:
    """Write RGB frames to ``path``: ``.gif`` (Pillow, no ffmpeg needed) or ``.mp4`` (needs imageio-ffmpeg).

    Raises:
        ValueError: no frames, frames of different shapes, bad ``fps``, an unknown
            extension, or MP4 without an ffmpeg backend.
    """
    import imageio.v3 as iio

    frames = [np.asarray(f) for f in frames]
    if not frames:
        raise ValueError("no frames to save")
    if len({f.shape for f in frames}) != 1 or frames[0].ndim != 3:
        raise ValueError("frames must all be (height, width, 3) images of one shape")
    fps = float(fps)
    if not np.isfinite(fps) or fps <= 0:
        raise ValueError(f"fps must be positive, got {fps}")
    path = Path(path)
    stack = np.stack(frames).astype(np.uint8)
    suffix = path.suffix.lower()
    if suffix == ".gif":
        iio.imwrite(path, stack, extension=".gif", duration=1000.0 / fps, loop=0)
    elif suffix == ".mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError as exc:
            raise ValueError("MP4 needs the imageio-ffmpeg package (pip install imageio-ffmpeg); "
                             "or save a .gif") from exc
        iio.imwrite(path, stack, extension=".mp4", fps=fps)
    else:
        raise ValueError(f"unknown video extension {path.suffix!r}; use .gif or .mp4")
    return path
