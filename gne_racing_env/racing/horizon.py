"""One car over a prediction horizon: the decision variables, dynamics rows, bounds and positions.

The racing game (:mod:`.game`) stacks one :class:`CarHorizon` per player; the opponent-blind
and best-response MPCs (:mod:`agents.baselines`) use one on its own. It is the single place
where the horizon model is written.

Decision variables of one car, stage by stage (``k = 0 .. N-1``)::

    z = [a_0, delta_0, v_1, e_psi_1, s_1, e_y_1,  ...,  a_{N-1}, delta_{N-1}, v_N, e_psi_N, s_N, e_y_N]

inputs in m/s^2 and rad, states in m/s, rad, m, m. Modelling choices (each one helps the
MCP solver and none changes the paper's game):

- The predicted state is the Frenet part ``[v, e_psi, s, e_y]`` only. The vehicle's
  ``X, Y`` states do not feed back into the other four, so the car's global position is
  taken from the track instead: ``p(s, e_y) = c(s) + e_y n(s)`` (centre line ``c`` and left
  normal ``n``). Same positions, a third fewer variables and equality rows.
- The dynamics rows come from :meth:`Vehicle.discrete_dynamics_casadi` (the vehicle's one
  definition), with fewer RK4 sub-steps than the simulator (default 1 per 0.1 s step, the
  Jacobian half the size of 2 sub-steps'; away from segment joins the one-step prediction
  differs from the 10-sub-step simulator by < 1e-4 at racing speeds, tested).
- The curvature in the prediction is :class:`SmoothedTrack`'s: the piecewise-constant
  ``kappa(s)`` blended over ``KAPPA_BLEND`` metres at every segment join. A jump in
  ``kappa`` makes the dynamics rows discontinuous in ``s``; with it, a predicted state
  sitting on a join has no exact KKT point and both IPOPT and the MCP solvers stall
  (measured: 13 of 100 random L-track starts before, see ``benchmarks/racing_solver_bench.py``).
  Positions use the exact centre line (it is C1 already).
- Speed ``0 <= v <= v_max`` and the input box are variable bounds: box bounds of the MCP,
  with no extra multipliers.
- The lane: the car body (a ``length x width`` box at heading error ``e_psi``) reaches
  ``(length/2) |sin e_psi| + (width/2) cos e_psi`` to each side of its centre, so it stays
  inside the track when, for both signs,
  ``+-e_y +- (length/2) sin e_psi + (width/2) cos e_psi - half_width <= 0``: four smooth
  private inequalities per step (:meth:`CarHorizon.lane_rows`). A plain bound
  ``|e_y| <= half_width - width/2`` lets the corner of a car angled at 0.2 rad cross the
  edge (the env's off-track rule); a bound for every heading (``half_width - hypot(length,
  width)/2``) forbids starts the env allows.
"""
from __future__ import annotations

import casadi as ca
import numpy as np

from ..checks import positive_int
from .track import Track
from .vehicle import DT, Vehicle, VehicleParams

#: Variables per stage: ``[a, delta, v, e_psi, s, e_y]``.
STAGE_SIZE = 6
#: Index of each variable inside a stage.
A, DELTA, V, E_PSI, S, E_Y = range(STAGE_SIZE)
#: Lane rows per step (:meth:`CarHorizon.lane_rows`).
LANE_ROWS = 4
#: Length (m) over which the curvature is blended at a segment join (logistic scale).
KAPPA_BLEND = 0.05
#: Columns of the full 6-state ``[v, e_psi, s, e_y, X, Y]`` held in a stage's state part.
FRENET_STATE = slice(0, 4)


class SmoothedTrack(Track):
    """``track`` with a smooth CasADi curvature: ``sum_i kappa_i (l((s - s_i)/w) - l((s - s_{i+1})/w))``.

    ``l`` is the logistic function and ``w = KAPPA_BLEND`` m; far from a join the value is the
    segment's curvature, at a join the mean of its neighbours'. Everything else (numpy
    lookups, geometry) is the exact track's.
    """

    def __init__(self, track: Track):
        super().__init__(track.segments, track.width, closed=track.closed, name=track.name)

    def kappa_casadi(self, s):
        s = self._casadi_s(s)
        starts, kappas = self.s_start, self.kappa_seg
        if self.closed:  # the neighbours across the seam: a lap before and after, where they reach
            starts = np.concatenate([starts - self.length, starts, starts + self.length])
            kappas = np.concatenate([kappas] * 3)
        ends = np.append(starts[1:], starts[-1] + self.segments[-1, 0])
        near = (kappas != 0.0) & (ends > -10 * KAPPA_BLEND) & (starts < self.length + 10 * KAPPA_BLEND)
        step = {}
        for e in np.concatenate([starts[near], ends[near]]):
            step.setdefault(float(e), 0.5 + 0.5 * ca.tanh((s - float(e)) / (2 * KAPPA_BLEND)))  # logistic, overflow-free
        return sum(float(k) * (step[float(a)] - step[float(b)])
                   for a, b, k in zip(starts[near], ends[near], kappas[near]))


class CarHorizon:
    """The horizon model of one car on ``track``.

    Args:
        track: the :class:`Track`.
        params: the car's :class:`VehicleParams`.
        horizon: number of steps ``N``. dt: step length (s).
        substeps: RK4 sub-steps per step in the prediction.
    """

    def __init__(self, track: Track, params: VehicleParams, horizon: int = 10, dt: float = DT, substeps: int = 1,
                 lane_margin: float = 0.0):
        horizon = positive_int("horizon", horizon)
        if not np.isfinite(lane_margin) or lane_margin < 0:
            raise ValueError(f"lane_margin must be a non-negative number of metres, got {lane_margin!r}")
        self.track, self.params = track, params
        #: Half width (m) the predicted body must stay within: the track's minus ``lane_margin``.
        self.half_width = track.half_width - float(lane_margin)
        self.horizon, self.dt = int(horizon), float(dt)
        self.vehicle = Vehicle(track, params, dt=dt, substeps=10)
        self.step = Vehicle(SmoothedTrack(track), params, dt=dt).discrete_dynamics_casadi(substeps)
        self.e_y_max = self.half_width - params.width / 2  # the lane bound at zero heading error
        if self.e_y_max <= 0:
            raise ValueError(f"a car {params.width} m wide does not fit on a track {track.width} m wide")
        self.size = STAGE_SIZE * self.horizon
        lo = np.array([params.a_min, -params.delta_max, 0.0, -np.inf, -np.inf, -np.inf])
        hi = np.array([params.a_max, params.delta_max, params.v_max, np.inf, np.inf, np.inf])
        self.lb, self.ub = np.tile(lo, self.horizon), np.tile(hi, self.horizon)

    # ------------------------------------------------------------------ symbolic pieces
    def stages(self, z) -> list:
        """``z`` split into ``N`` stage columns (SX or numpy)."""
        return [z[k * STAGE_SIZE:(k + 1) * STAGE_SIZE] for k in range(self.horizon)]

    def dynamics(self, z: ca.SX, x0: ca.SX) -> ca.SX:
        """Equality rows ``x_{k+1} - f(x_k, u_k) = 0`` (4 per step) from the 6-state ``x0``."""
        rows, x = [], x0
        for stage in self.stages(z):
            u, x_next = stage[A:DELTA + 1], stage[V:]
            rows.append(x_next - self.step(x, u)[FRENET_STATE])
            x = ca.vertcat(x_next, 0, 0)  # X, Y do not enter the Frenet derivative
        return ca.vertcat(*rows)

    def lane_rows(self, z: ca.SX) -> ca.SX:
        """Inequalities ``<= 0`` keeping the body inside the track, 4 per step (module docstring)."""
        p, rows = self.params, []
        for stage in self.stages(z):
            along = p.length / 2 * ca.sin(stage[E_PSI])
            across = p.width / 2 * ca.cos(stage[E_PSI]) - self.half_width
            rows += [stage[E_Y] + along + across, stage[E_Y] - along + across,
                     -stage[E_Y] + along + across, -stage[E_Y] - along + across]
        return ca.vertcat(*rows)

    def position(self, s, e_y):
        """Global position ``(X, Y)`` (m) of Frenet ``(s, e_y)``; CasADi in, CasADi out."""
        cx, cy = self.track.centerline_casadi(s)
        theta = self.track.heading_casadi(s)
        return ca.vertcat(cx - e_y * ca.sin(theta), cy + e_y * ca.cos(theta))

    def positions(self, z) -> list:
        """Predicted positions at ``k = 1..N`` (SX columns)."""
        return [self.position(stage[S], stage[E_Y]) for stage in self.stages(z)]

    def progress(self, z):
        """Arc length at the end of the horizon ``s_N`` (m)."""
        return z[self.size - STAGE_SIZE + S]

    def effort(self, z):
        """``sum_k ||u_k||^2`` over the horizon."""
        return sum(ca.sumsqr(stage[A:DELTA + 1]) for stage in self.stages(z))

    # ------------------------------------------------------------------ numeric helpers
    def lane_keeping(self, x: np.ndarray, a: float = 0.0, gain: float = 1.5) -> np.ndarray:
        """Input ``[a, delta]`` that follows the centre line's curvature and holds the car's lane.

        ``delta = atan((l_f + l_r) kappa(s)) - gain (e_psi + e_y - clip(e_y, +-e_y_max))``:
        curvature feed-forward and heading-error correction; the lateral offset is held where
        it is inside the lane bound and steered back to the bound from outside. Clipped to
        the input bounds.
        """
        p = self.params
        outside = x[3] - np.clip(x[3], -self.e_y_max, self.e_y_max)
        delta = np.arctan((p.l_f + p.l_r) * self.track.kappa_theta_scalar(float(x[2]))[0]) - gain * (x[1] + outside)
        return np.clip([a, delta], p.input_low, p.input_high)

    def _advance(self, x6: np.ndarray, a: float) -> np.ndarray:
        """One stage ``[u, x_next[:4]]`` of the lane-keeping controller from the 6-state ``x6``."""
        u = self.lane_keeping(x6, a)
        return np.concatenate([u, self.vehicle.step_batch(x6[None, :], u[None, :])[0, FRENET_STATE]])

    def lane_keeping_rollout(self, x0: np.ndarray, a: float = 0.0) -> np.ndarray:
        """``z`` of the closed-loop :meth:`lane_keeping` controller from the 6-state ``x0``: a cold start."""
        stages, x = [], np.asarray(x0, dtype=float)
        for _ in range(self.horizon):
            stages.append(self._advance(x, a))
            x = np.concatenate([stages[-1][V:], [0.0, 0.0]])
        return np.clip(np.concatenate(stages), self.lb, self.ub)

    def shift(self, z: np.ndarray) -> np.ndarray:
        """``z`` one step later: stages ``1..N-1`` moved forward, a lane-keeping stage (``a = 0``) appended."""
        z = np.asarray(z, dtype=float)
        last = np.concatenate([z[-STAGE_SIZE + V:], [0.0, 0.0]])
        return np.clip(np.concatenate([z[STAGE_SIZE:], self._advance(last, 0.0)]), self.lb, self.ub)

    def inputs(self, z: np.ndarray) -> np.ndarray:
        """Inputs ``(N, 2)`` ``[a, delta]`` of a numeric ``z``."""
        return np.asarray(z, dtype=float).reshape(self.horizon, STAGE_SIZE)[:, A:DELTA + 1].copy()

    def frenet_states(self, z: np.ndarray, x0: np.ndarray) -> np.ndarray:
        """Frenet states ``(N+1, 4)`` ``[v, e_psi, s, e_y]`` of a numeric ``z`` from the state ``x0``."""
        st = np.asarray(z, dtype=float).reshape(self.horizon, STAGE_SIZE)
        return np.vstack([np.asarray(x0, dtype=float)[FRENET_STATE], st[:, V:]])

    def trajectory(self, z: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(states (N+1, 6), inputs (N, 2))`` of a numeric ``z``; ``X, Y`` from the track."""
        frenet = self.frenet_states(z, x0)
        X, Y, _ = self.track.frenet_to_global(frenet[:, 2], frenet[:, 3])
        return np.column_stack([frenet, X, Y]), self.inputs(z)


def shift_blocks(values: np.ndarray, block: int) -> np.ndarray:
    """Per-step values (``block`` entries per step) one step later: the first step's dropped, the last repeated."""
    values = np.asarray(values, dtype=float)
    return np.concatenate([values[block:], values[-block:]])
