"""Race tracks built from arc-length / radius segments, with Frenet <-> global conversion.

A track is a list of segments ``[length_m, radius_m]`` laid end to end from the origin,
heading along +X. Radius ``0`` is a straight, a positive radius turns left
(counter-clockwise), a negative one right; the curvature ``kappa = 1/radius`` (1/m) is
piecewise constant. A point is described in the Frenet frame by the arc length ``s`` (m)
along the centre line, the lateral offset ``e_y`` (m, left of the centre line positive) and
the heading error ``e_psi = psi - theta(s)`` (rad), ``theta(s)`` being the centre-line
heading.

Closed tracks (loops) wrap ``s`` modulo their length, so ``s`` may be given unwrapped
(race progress). Open tracks are extended beyond both ends by straight tangent lines
(``kappa = 0``), so a car that overshoots the end still has a well-defined Frenet state.
"""
from __future__ import annotations

import bisect
import math

import casadi as ca
import numpy as np

__all__ = ["Track", "make_track", "TRACK_NAMES"]

# Closure tolerances of the automatic ``closed=None`` detection.
_CLOSE_POSITION_TOL = 1e-3  # m
_CLOSE_HEADING_TOL = 1e-3  # rad, against a whole turn of +-2 pi


def _wrap_angle(angle):
    """Wrap an angle (rad) to ``[-pi, pi)``."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


class Track:
    """A track of constant width along a piecewise-circular centre line.

    Args:
        segments: ``[[length_m, radius_m], ...]``; lengths > 0, radius 0 for a straight,
            ``|radius|`` larger than the half width for a turn (else the inner edge folds).
        width: track width (m), boundaries at ``e_y = +-width/2``.
        closed: ``True`` for a loop (``ValueError`` if the segments do not close), ``False``
            for an open track, ``None`` to detect a loop (end within 1 mm of the start and
            the heading turned by +-360 deg).
        name: a label.

    Attributes:
        name, segments ((k, 2) array), width, half_width, length (m), closed,
        s_start ((k,) arc length where each segment starts), kappa_seg ((k,) 1/m),
        theta_start ((k,) rad), xy_start ((k, 2) m): the segments' start poses.
    """

    def __init__(self, segments, width: float, closed: bool | None = None, name: str = "custom"):
        seg = np.asarray(segments, dtype=float)
        if seg.ndim != 2 or seg.shape[1] != 2 or seg.shape[0] == 0:
            raise ValueError(f"segments must be a non-empty list of [length, radius] pairs, got shape {seg.shape}")
        if not np.all(np.isfinite(seg)):
            raise ValueError("segments must be finite")
        if np.any(seg[:, 0] <= 0):
            raise ValueError("segment lengths must be positive")
        width = float(width)
        if not np.isfinite(width) or width <= 0:
            raise ValueError(f"width must be a positive number, got {width}")
        turns = seg[:, 1] != 0
        if np.any(np.abs(seg[turns, 1]) <= width / 2):
            raise ValueError(f"every turn radius must exceed the half width {width / 2} m")
        self.name = str(name)
        self.segments = seg
        self.width = width
        self.half_width = width / 2
        self.kappa_seg = np.where(turns, 1.0 / np.where(turns, seg[:, 1], 1.0), 0.0)
        self.s_start = np.concatenate([[0.0], np.cumsum(seg[:, 0])[:-1]])
        self.length = float(np.sum(seg[:, 0]))
        k = len(seg)
        self.theta_start = np.zeros(k)
        self.xy_start = np.zeros((k, 2))
        theta, xy = 0.0, np.zeros(2)
        for i, (length, _) in enumerate(seg):
            self.theta_start[i], self.xy_start[i] = theta, xy
            xy = self._segment_point(i, length)
            theta = theta + self.kappa_seg[i] * length
        self.end_xy, self.end_theta = xy, theta
        closes = (np.hypot(*(xy - self.xy_start[0])) <= _CLOSE_POSITION_TOL
                  and abs(abs(theta) - 2 * np.pi) <= _CLOSE_HEADING_TOL)
        if closed and not closes:
            raise ValueError(f"closed=True but the segments end {np.hypot(*(xy - self.xy_start[0])):.4g} m from "
                             f"the start with heading {np.degrees(theta):.4g} deg (need 1 mm and +-360 deg)")
        self.closed = bool(closes) if closed is None else bool(closed)
        # Plain-Python copies for the scalar fast path used by the simulator.
        self._s_start_list = self.s_start.tolist()
        self._kappa_list = self.kappa_seg.tolist()
        self._theta_list = self.theta_start.tolist()

    def __repr__(self) -> str:
        kind = "closed" if self.closed else "open"
        return f"Track({self.name!r}, {len(self.segments)} segments, {self.length:.4f} m, width {self.width} m, {kind})"

    # ------------------------------------------------------------------ lookups (numpy)
    def _segment_point(self, i: int, t):
        """Centre-line point at distance ``t`` into segment ``i`` (numpy, no clamping)."""
        x0, y0 = self.xy_start[i]
        th0, kap = self.theta_start[i], self.kappa_seg[i]
        t = np.asarray(t, dtype=float)
        if kap == 0.0:
            return np.stack([x0 + t * np.cos(th0), y0 + t * np.sin(th0)], axis=-1)
        th = th0 + kap * t
        return np.stack([x0 + (np.sin(th) - np.sin(th0)) / kap, y0 - (np.cos(th) - np.cos(th0)) / kap], axis=-1)

    def wrap(self, s):
        """``s mod length`` (m) on closed tracks; ``s`` unchanged on open ones."""
        if self.closed:
            return np.mod(s, self.length)
        return np.asarray(s, dtype=float) if not np.isscalar(s) else float(s)

    def signed_gap(self, s_a, s_b):
        """``s_a - s_b`` (m); on a closed track the shortest signed distance, in ``[-L/2, L/2)``.
        Numbers give a float; arrays an array (element-wise, the same arithmetic)."""
        d = s_a - s_b
        if self.closed:
            d = (d + 0.5 * self.length) % self.length - 0.5 * self.length
        return d if isinstance(d, np.ndarray) else float(d)

    def _locate(self, s):
        """(wrapped s, segment index, distance into the segment) for an array of ``s``.

        On open tracks ``s < 0`` and ``s > length`` map to the virtual tangent straights,
        flagged by the index ``-1`` (before the start) and ``k`` (after the end).
        """
        s = np.asarray(self.wrap(np.asarray(s, dtype=float)), dtype=float)
        idx = np.searchsorted(self.s_start, s, side="right") - 1
        k = len(self.segments)
        if self.closed:
            idx = np.minimum(np.maximum(idx, 0), k - 1)
        else:
            idx = np.where(s > self.length, k, idx)
        return s, idx, s - np.where(idx >= 0, self.s_start[np.minimum(np.maximum(idx, 0), k - 1)], 0.0)

    def kappa(self, s) -> np.ndarray:
        """Centre-line curvature (1/m) at arc length ``s`` (m); 0 beyond the ends of open tracks."""
        _, idx, _ = self._locate(s)
        k = len(self.segments)
        return np.where((idx >= 0) & (idx < k), self.kappa_seg[np.clip(idx, 0, k - 1)], 0.0)

    def heading(self, s) -> np.ndarray:
        """Centre-line heading ``theta(s)`` (rad, from +X, counter-clockwise), continuous along a lap."""
        return self._heading_at(*self._locate(s))

    def _heading_at(self, s_w, idx, t) -> np.ndarray:
        """:meth:`heading` from what :meth:`_locate` returns (wrapped s, segment, distance into it)."""
        k = len(self.segments)
        inside = (idx >= 0) & (idx < k)
        j = np.clip(idx, 0, k - 1)
        theta = self.theta_start[j] + np.where(inside, self.kappa_seg[j], 0.0) * t
        return np.where(idx < 0, self.theta_start[0], np.where(idx >= k, self.end_theta, theta))

    def centerline(self, s):
        """Centre-line position ``(X, Y)`` (m) at arc length ``s`` (m), vectorized."""
        return self._centerline_at(*self._locate(s))

    def _centerline_at(self, s_w, idx, t):
        """:meth:`centerline` from what :meth:`_locate` returns (wrapped s, segment, distance into it)."""
        k = len(self.segments)
        j = np.clip(idx, 0, k - 1)
        kap = self.kappa_seg[j]
        th0 = self.theta_start[j]
        x0, y0 = self.xy_start[j, 0], self.xy_start[j, 1]
        straight = kap == 0.0
        safe = np.where(straight, 1.0, kap)
        th = th0 + kap * t
        x = np.where(straight, x0 + t * np.cos(th0), x0 + (np.sin(th) - np.sin(th0)) / safe)
        y = np.where(straight, y0 + t * np.sin(th0), y0 - (np.cos(th) - np.cos(th0)) / safe)
        if not self.closed:  # virtual tangent straights beyond the ends
            before, after = idx < 0, idx >= k
            x = np.where(before, s_w * np.cos(self.theta_start[0]), x)
            y = np.where(before, s_w * np.sin(self.theta_start[0]), y)
            d = s_w - self.length
            x = np.where(after, self.end_xy[0] + d * np.cos(self.end_theta), x)
            y = np.where(after, self.end_xy[1] + d * np.sin(self.end_theta), y)
        return x, y

    def kappa_theta_scalar(self, s: float) -> tuple[float, float]:
        """``(kappa(s), theta(s))`` for one Python float ``s``: the simulator's fast path."""
        if self.closed:
            s = s % self.length
        elif s < 0.0:
            return 0.0, self._theta_list[0]
        elif s > self.length:
            return 0.0, self.end_theta
        i = bisect.bisect_right(self._s_start_list, s) - 1
        kap = self._kappa_list[i]
        return kap, self._theta_list[i] + kap * (s - self._s_start_list[i])

    # ------------------------------------------------------------------ frames
    def frenet_to_global(self, s, e_y, e_psi=0.0):
        """Frenet ``(s, e_y, e_psi)`` -> global ``(X, Y, psi)`` (m, m, rad), vectorized."""
        located = self._locate(s)
        x, y = self._centerline_at(*located)
        theta = self._heading_at(*located)
        e_y = np.asarray(e_y, dtype=float)
        return x - e_y * np.sin(theta), y + e_y * np.cos(theta), theta + np.asarray(e_psi, dtype=float)

    def global_to_frenet(self, X, Y, psi=None):
        """Global ``(X, Y[, psi])`` -> Frenet ``(s, e_y, e_psi)`` by exact projection on the segments.

        ``s`` is in ``[0, length)`` on closed tracks; on open tracks points past the ends
        project on the tangent extensions (``s < 0`` or ``s > length``). ``e_psi`` is wrapped
        to ``[-pi, pi)`` and is ``None`` when ``psi`` is not given. Vectorized over points.
        """
        X = np.asarray(X, dtype=float)
        Y = np.asarray(Y, dtype=float)
        shape = np.broadcast(X, Y).shape
        px, py = np.broadcast_to(X, shape).reshape(-1, 1), np.broadcast_to(Y, shape).reshape(-1, 1)
        L = self.segments[:, 0][None, :]
        kap = self.kappa_seg[None, :]
        th0 = self.theta_start[None, :]
        x0, y0 = self.xy_start[None, :, 0], self.xy_start[None, :, 1]
        straight = kap == 0.0
        # Straights: project on the line and clamp to the segment.
        t_line = (px - x0) * np.cos(th0) + (py - y0) * np.sin(th0)
        # Arcs: the foot point lies on the ray from the centre through the point.
        radius = np.where(straight, 1.0, 1.0 / np.where(straight, 1.0, kap))
        cx, cy = x0 - radius * np.sin(th0), y0 + radius * np.cos(th0)
        sgn = np.sign(radius)
        th_foot = np.arctan2(sgn * (px - cx), -sgn * (py - cy))
        t_arc = np.mod((th_foot - th0) * sgn, 2 * np.pi) / np.abs(np.where(straight, 1.0, kap))
        t = np.where(straight, t_line, t_arc)
        beyond = t > L
        # Past the arc's end: the nearer end point is the foot (t mod 2 pi wrapped past L).
        t_end = np.where((t - L) * np.abs(kap) < (2 * np.pi - t * np.abs(kap)), L, 0.0)
        t = np.where(straight, np.clip(t_line, 0.0, L), np.where(beyond, t_end, t))
        th = th0 + kap * t
        safe = np.where(straight, 1.0, kap)
        fx = np.where(straight, x0 + t * np.cos(th0), x0 + (np.sin(th) - np.sin(th0)) / safe)
        fy = np.where(straight, y0 + t * np.sin(th0), y0 - (np.cos(th) - np.cos(th0)) / safe)
        dist = np.hypot(px - fx, py - fy)
        s_cand = self.s_start[None, :] + t
        ey_cand = -(px - fx) * np.sin(th) + (py - fy) * np.cos(th)
        th_cand = th  # (points, segments) like every candidate array
        if not self.closed:  # tangent rays before the start (the origin) and after the end
            c0, s0 = math.cos(self.theta_start[0]), math.sin(self.theta_start[0])
            t0 = np.minimum(px[:, 0] * c0 + py[:, 0] * s0, 0.0)
            ce, se = math.cos(self.end_theta), math.sin(self.end_theta)
            te = np.maximum((px[:, 0] - self.end_xy[0]) * ce + (py[:, 0] - self.end_xy[1]) * se, 0.0)
            rx0, ry0 = t0 * c0, t0 * s0
            rxe, rye = self.end_xy[0] + te * ce, self.end_xy[1] + te * se
            dist = np.column_stack([dist, np.hypot(px[:, 0] - rx0, py[:, 0] - ry0), np.hypot(px[:, 0] - rxe, py[:, 0] - rye)])
            s_cand = np.column_stack([s_cand, t0, self.length + te])
            ey_cand = np.column_stack([ey_cand, -(px[:, 0] - rx0) * s0 + (py[:, 0] - ry0) * c0,
                                       -(px[:, 0] - rxe) * se + (py[:, 0] - rye) * ce])
            th_cand = np.column_stack([th, np.full(len(px), self.theta_start[0]), np.full(len(px), self.end_theta)])
        best = np.argmin(dist, axis=1)
        rows = np.arange(len(best))
        s = s_cand[rows, best]
        if self.closed:
            s = np.mod(s, self.length)
        e_y = ey_cand[rows, best].reshape(shape)
        s = s.reshape(shape)
        if psi is None:
            return s, e_y, None
        e_psi = _wrap_angle(np.asarray(psi, dtype=float) - th_cand[rows, best].reshape(shape))
        return s, e_y, e_psi

    # ------------------------------------------------------------------ CasADi twins of the lookups
    def _casadi_s(self, s):
        """Wrap a CasADi ``s`` into ``[0, length)`` on closed tracks (``s - L floor(s/L)``)."""
        if self.closed:
            return s - self.length * ca.floor(s / self.length)
        return s

    def _casadi_segment(self, s):
        """``(t, row)`` of a CasADi ``s``: ``t`` the distance into its segment (m) and ``row``
        the segment's ``[s_0, x_0, y_0, theta_0, kappa, sin theta_0, cos theta_0, divisor,
        straight]`` (``divisor``: ``kappa``, or 1 on a straight; ``straight``: 1 or 0); open
        tracks add the tangent straights before the start and after the end.

        The row is *selected* (an ``if_else`` chain over constants) and the callers evaluate
        one formula with it. An expression graph evaluates every branch of an ``if_else`` with
        its derivatives, so one formula per segment would cost the whole track at every lookup
        (the two-car L-track game's Jacobian: 118k instructions that way, 102k this way).
        """
        def row(s0, xy, theta, kappa):
            return ca.DM([float(s0), float(xy[0]), float(xy[1]), float(theta), float(kappa), math.sin(theta),
                          math.cos(theta), float(kappa) if kappa != 0.0 else 1.0, float(kappa == 0.0)])

        s = self._casadi_s(s)
        k = len(self.segments)
        rows = [row(*args) for args in zip(self.s_start, self.xy_start, self.theta_start, self.kappa_seg)]
        out = rows[k - 1] if self.closed else row(self.length, self.end_xy, self.end_theta, 0.0)
        upper = np.append(self.s_start[1:], self.length)
        last = k - 1 if self.closed else k  # on closed tracks the last segment takes the seam
        for i in reversed(range(last)):
            out = ca.if_else(s < upper[i], rows[i], out)
        if not self.closed:
            out = ca.if_else(s < 0, row(0.0, self.xy_start[0], self.theta_start[0], 0.0), out)
        return s - out[0], out

    def kappa_casadi(self, s):
        """:meth:`kappa` for a CasADi SX/MX ``s`` (piecewise constant)."""
        return self._casadi_segment(s)[1][4]

    def heading_casadi(self, s):
        """:meth:`heading` for a CasADi SX/MX ``s`` (piecewise linear)."""
        t, row = self._casadi_segment(s)
        return row[3] + row[4] * t

    def centerline_casadi(self, s):
        """:meth:`centerline` for a CasADi SX/MX ``s``: returns ``(X, Y)``."""
        t, row = self._casadi_segment(s)
        x0, y0, theta0, sin0, cos0, divisor, straight = (row[j] for j in (1, 2, 3, 5, 6, 7, 8))
        line = (x0 + t * cos0, y0 + t * sin0)
        turns = self.kappa_seg != 0.0
        if not turns.any():
            return line
        theta = theta0 + divisor * t
        arc = (x0 + (ca.sin(theta) - sin0) / divisor, y0 - (ca.cos(theta) - cos0) / divisor)
        if turns.all() and self.closed:  # no straight anywhere, not even beyond the ends
            return arc
        return ca.if_else(straight, line[0], arc[0]), ca.if_else(straight, line[1], arc[1])

    # ------------------------------------------------------------------ drawing
    def sample_s(self, ds: float = 0.02) -> np.ndarray:
        """Arc lengths from 0 to ``length`` with spacing <= ``ds`` (m), every segment end included."""
        ds = float(ds)
        if not np.isfinite(ds) or ds <= 0:
            raise ValueError(f"ds must be positive, got {ds}")
        parts = [np.linspace(s0, s0 + length, max(1, int(np.ceil(length / ds))) + 1)[:-1]
                 for s0, length in zip(self.s_start, self.segments[:, 0])]
        return np.concatenate(parts + [[self.length]])

    def boundaries(self, ds: float = 0.02):
        """Left and right boundary polylines, each ``(n, 2)`` (m), at ``e_y = +-half_width``."""
        s = self.sample_s(ds)
        xl, yl, _ = self.frenet_to_global(s, self.half_width)
        xr, yr, _ = self.frenet_to_global(s, -self.half_width)
        return np.column_stack([xl, yl]), np.column_stack([xr, yr])


# ---------------------------------------------------------------------- built-in tracks
_BUILTIN = {
    # BARC L-shaped loop (Berkeley MPC lab), counter-clockwise, 17.4614 m.
    "L": dict(segments=[[2.251, 0.0], [3.6207, 1.1525], [0.901, 0.0], [1.6025, -1.0202], [0.15, 0.0],
                        [3.8584, 1.2282], [2.2545, 0.0], [1.9174, 1.2206], [0.9059, 0.0]], width=1.1),
    "straight": dict(segments=[[10.0, 0.0]], width=1.0),
    # The paper's second qualitative example: a quarter left turn of radius 1 m between straights.
    "curve": dict(segments=[[3.0, 0.0], [np.pi / 2 * 1.0, 1.0], [5.0, 0.0]], width=1.0),
}
TRACK_NAMES: tuple[str, ...] = tuple(_BUILTIN)


def make_track(name: "str | Track", **overrides) -> Track:
    """A built-in track by name (``TRACK_NAMES``); ``overrides`` replace ``segments``, ``width``, ``closed``.

    A :class:`Track` given instead of a name is returned as it is (no overrides allowed), so
    that every API taking "a track or a built-in name" calls this one function.

    Raises:
        ValueError: unknown name (the message lists the available ones), unknown override,
            or something that is neither a name nor a Track.
    """
    if isinstance(name, Track):
        if overrides:
            raise ValueError("track options apply to built-in names only, not to a Track")
        return name
    if not isinstance(name, str) or name not in _BUILTIN:
        raise ValueError(f"unknown track {name!r}; available: {', '.join(TRACK_NAMES)}")
    allowed = {"segments", "width", "closed"}
    bad = set(overrides) - allowed
    if bad:
        raise ValueError(f"unknown track option(s) {sorted(bad)}; allowed: {sorted(allowed)}")
    spec = {**_BUILTIN[name], **overrides}
    return Track(spec["segments"], spec["width"], closed=spec.get("closed"), name=name)
