"""Drawing races: RGB frames with Pillow, a matplotlib window, GIF/MP4 files with imageio.

Frames are drawn with Pillow's ``ImageDraw`` (no anti-aliasing; about 1.3 ms a frame on the
L track at 800 px, where redrawing a matplotlib Agg canvas takes about 35 ms): the track surface, its boundaries and dashed centre
line are drawn once into a background image; each frame adds the cars as oriented boxes
(a darker nose marks the front), optional predicted trajectories as polylines, a label per
car (a dark box with the car's colour as its border, joined to the car by a line), a white
ring around highlighted cars (the ego) and caption lines in the top-left corner. Text is
drawn without anti-aliasing, so frames keep a small exact palette (GIFs store them
losslessly). Car colours come from :mod:`.palette`, shared with every figure.
World coordinates are metres, +Y up on screen.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from ..racing.track import Track
from .palette import CAR_COLORS

__all__ = ["Renderer", "save_episode"]

BACKGROUND = (34, 110, 50)
SURFACE = (90, 90, 96)
BOUNDARY = (245, 245, 245)
CENTERLINE = (200, 190, 80)
TEXT = (255, 255, 255)
TEXT_BOX = (20, 20, 24)
HIGHLIGHT = (255, 255, 255)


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
        self.font_px = max(10, width // 55)
        self.font = ImageFont.load_default(size=self.font_px)

    def __setstate__(self, state):
        self.__dict__.update(state)
        self.font = ImageFont.load_default(size=self.font_px)

    def __getstate__(self):
        """Pickle without the matplotlib window and the font (rebuilt on unpickling)."""
        return {**self.__dict__, "_window": None, "font": None}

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

    def frame(self, poses, sizes, plans=None, colors=CAR_COLORS, labels=None, highlight=(), caption=()) -> np.ndarray:
        """An RGB frame ``(height, width, 3)`` uint8.

        Args:
            poses: ``[(X, Y, psi), ...]`` per car (m, m, rad).
            sizes: ``[(length, width), ...]`` per car (m).
            plans: optional ``{car index: (N, 2) xy array}`` drawn as polylines with dots.
            colors: RGB per car index (cycled).
            labels: optional text per car index (``None``: no label).
            highlight: car indices ringed in white (the ego).
            caption: lines of text for the top-left corner.
        """
        img = self.background.copy()
        draw = ImageDraw.Draw(img)
        draw.fontmode = "1"  # no anti-aliasing: a small exact palette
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
            if i in highlight:
                ring = self.box_corners(x, y, psi, length + 0.12, width + 0.12)
                draw.polygon([tuple(p) for p in self.to_pixels(ring)], outline=HIGHLIGHT, width=2)
        self._draw_labels(draw, poses, colors, labels or [])
        if caption:
            self._text_box(draw, (6, 6), "\n".join(caption), TEXT_BOX)
        return np.asarray(img)

    _PAD = 4  # px between a text box's border and its text

    def _measure(self, draw, xy, text, anchor_right=False, anchor_bottom=False):
        """The pixel box ``(x0, y0, x1, y1)`` of :meth:`_text_box`, kept inside the image."""
        left, top, right, bottom = draw.multiline_textbbox((0, 0), text, font=self.font, spacing=3)
        w, h = right - left + 2 * self._PAD, bottom - top + 2 * self._PAD
        x0 = xy[0] - w if anchor_right else xy[0]
        y0 = xy[1] - h if anchor_bottom else xy[1]
        x0 = min(max(0, x0), self.size[0] - w - 1)
        y0 = min(max(0, y0), self.size[1] - h - 1)
        return x0, y0, x0 + w, y0 + h

    def _text_box(self, draw, xy, text, border, anchor_right=False, anchor_bottom=False):
        """White text on a dark box with a 2 px ``border`` colour; ``xy`` is the box's top-left
        corner (its right / bottom edge with the anchors). Returns the box."""
        box = self._measure(draw, xy, text, anchor_right, anchor_bottom)
        left, top, _, _ = draw.multiline_textbbox((0, 0), text, font=self.font, spacing=3)
        draw.rectangle(box, fill=TEXT_BOX, outline=border, width=2)
        draw.multiline_text((box[0] + self._PAD - left, box[1] + self._PAD - top), text, fill=TEXT, font=self.font,
                            spacing=3)
        return box

    def _draw_labels(self, draw, poses, colors, labels) -> None:
        """Each label beside its car, joined to it by a line in the car's colour, at the first of
        eight places (above-right, below-left, below-right, above-left; near, then farther) that
        covers no car and no earlier label, else where it covers the least (cars count 10x)."""
        reach = 0.25 * self.scale + 2  # px: a car's half length and then some
        cars = [(cx - reach, cy - reach, cx + reach, cy + reach)
                for cx, cy in (self.to_pixels([x, y]) for x, y, _ in poses)]
        placed = []
        near = 1.6 * self.font_px
        places = [(right, bottom, k * dx, k * dy) for k in (near, 2.5 * near)
                  for right, bottom, dx, dy in ((False, True, 1, -1), (True, False, -1, 1),
                                                (False, False, 1, 1), (True, True, -1, -1))]
        for i, text in enumerate(labels):
            if not text or i >= len(poses):
                continue
            cx, cy = self.to_pixels([poses[i][0], poses[i][1]])

            def cost(place):
                box = self._measure(draw, (cx + place[2], cy + place[3]), text, place[0], place[1])
                return 10 * sum(_overlap(box, c) for c in cars) + sum(_overlap(box, p) for p in placed)

            right, bottom, dx, dy = min(places, key=cost)  # the first of the cheapest
            color = colors[i % len(colors)]
            draw.line([(cx, cy), (cx + dx, cy + dy)], fill=color, width=2)
            placed.append(self._text_box(draw, (cx + dx, cy + dy), text, color, right, bottom))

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


def _overlap(a, b) -> float:
    """Overlap area (px^2) of pixel boxes ``(x0, y0, x1, y1)``."""
    return max(0.0, min(a[2], b[2]) - max(a[0], b[0])) * max(0.0, min(a[3], b[3]) - max(a[1], b[1]))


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
