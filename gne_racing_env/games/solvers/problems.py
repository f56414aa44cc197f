"""Test problems for the MCP solvers, with known answers or checkable certificates.

- :func:`path_lcp` -- PATH's own 4x4 LCP, solution ``(2.8, 0, 0.8, 1.2)``;
- :func:`random_monotone_lcp` -- ``M = B B' + S - S'`` (positive semidefinite plus skew);
- :func:`infeasible_mcp` -- two players, ``x, y >= 0`` with shared ``x + y <= -1``: no solution;
- :func:`interacting_game` -- a two-player receding-horizon game (double integrators in the
  plane, horizon ``N``) with a nonconvex collision-avoidance coupling that is active, its
  KKT conditions written out directly as a parametric MCP (independent of the GNEP builder).

The game's KKT MCP (one ``sigma`` per shared row, scaled per player by ``a_i``)::

    z = [x1, x2, mu1, mu2, lam1, lam2, sigma]
    F = [grad_x1 L1, grad_x2 L2, h1, h2, -g1, -g2, -s],  lam, sigma >= 0, the rest free,
    L_i = J_i + mu_i' h_i + lam_i' g_i + (a_i sigma)' s.

Each player's variables are ``x_i = [u_0..u_{N-1}, q_1..q_N]`` with input ``u = (ax, ay)``
(m/s^2) and state ``q = (px, py, vx, vy)`` (m, m/s); ``h_i`` is the dynamics,
``g_i`` the input and speed boxes, ``s_k = d_safe^2 - ||p1_k - p2_k||^2 <= 0``.
"""
from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..mcp import ParametricMCP


def path_lcp() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(M, q, z*)`` of PATH's 4x4 LCP ``0 <= z ⟂ M z + q >= 0``."""
    M = np.array([[0, 0, -1, -1], [0, 0, 1, -2], [1, -1, 2, -2], [1, 2, -2, 4]], dtype=float)
    q = np.array([2, 2, -2, -6], dtype=float)
    return M, q, np.array([2.8, 0.0, 0.8, 1.2])


def random_monotone_lcp(rng: np.random.Generator, n: int, rank: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(M, q)`` with ``M = B B' + S - S'`` (monotone, singular when ``rank < n``) and a
    ``q`` built so a solution exists (from a random complementary pair)."""
    rank = n if rank is None else rank
    B = rng.standard_normal((n, rank))
    S = rng.standard_normal((n, n))
    M = B @ B.T + S - S.T
    z = np.where(rng.random(n) < 0.5, rng.random(n) * 2, 0.0)
    w = np.where(z > 0, 0.0, rng.random(n) * 2)
    return M, w - M @ z


def infeasible_mcp():
    """``ParametricMCP`` of ``min (x-1)^2``, ``min (y-1/2)^2`` with ``x, y >= 0`` and shared
    ``x + y <= -1``: ``z = [x, y, sigma]``, no solution exists."""
    z = ca.SX.sym("z", 3)
    x, y, s = z[0], z[1], z[2]
    F = ca.vertcat(2 * (x - 1) + s, 2 * (y - 0.5) + s, -(x + y + 1))
    return ParametricMCP(F, z, lb=[0, 0, 0], ub=np.inf, name="infeasible", jit=False)


@dataclass
class InteractingGame:
    """A compiled two-player game family: ``mcp`` plus where things live in ``z`` and ``theta``.

    ``theta = [q0_1 (4), q0_2 (4), goal_1 (2), goal_2 (2), a_1, a_2]``: initial states,
    goal positions (m) and the two players' shared-multiplier factors.
    """

    mcp: object
    horizon: int
    dt: float
    d_safe: float
    n_x: int  # variables per player
    n_mu: int
    n_lam: int

    def sample_theta(self, rng: np.random.Generator, scenario: str = "head_on", factors: tuple | None = None) -> np.ndarray:
        """A random instance. ``head_on``: the players start ~6 m apart facing each other and
        their goals lie behind each other, so they must pass (collision rows active);
        ``lane_change``: side by side in lanes 1 m apart, player 1 wants player 2's lane.
        ``factors``: ``(a_1, a_2)``, default random in ``[0.2, 5]`` (unequal)."""
        a = np.exp(rng.uniform(np.log(0.2), np.log(5.0), 2)) if factors is None else np.asarray(factors, float)
        if scenario == "head_on":
            y1, y2 = rng.uniform(-0.15, 0.15, 2)
            q1 = [-3.0, y1, rng.uniform(0.5, 1.5), 0.0]
            q2 = [3.0, y2, -rng.uniform(0.5, 1.5), 0.0]
            g1, g2 = [3.0, rng.uniform(-0.2, 0.2)], [-3.0, rng.uniform(-0.2, 0.2)]
        elif scenario == "lane_change":
            dx = rng.uniform(-0.6, 0.6)
            v1, v2 = rng.uniform(1.0, 1.5, 2)
            q1 = [0.0, 0.0, v1, 0.0]
            q2 = [dx, 1.0, v2, 0.0]
            g1 = [0.0 + 3.0 * v1, 1.0]
            g2 = [dx + 3.0 * v2, 1.0]
        else:
            raise ValueError(f"unknown scenario {scenario!r}; choose 'head_on' or 'lane_change'")
        return np.concatenate([q1, q2, g1, g2, a])

    def rollout_guess(self, theta: np.ndarray) -> np.ndarray:
        """A cold start: both players coast at their initial velocity, multipliers zero."""
        N, dt = self.horizon, self.dt
        z = np.zeros(self.mcp.n)
        for i in range(2):
            q0 = theta[4 * i: 4 * i + 4]
            k = np.arange(1, N + 1)[:, None]
            states = np.hstack([q0[:2] + k * dt * q0[2:], np.tile(q0[2:], (N, 1))])
            start = i * self.n_x + 2 * N
            z[start: start + 4 * N] = states.reshape(-1)
        return z


def interacting_game(horizon: int = 10, dt: float = 0.2, d_safe: float = 0.6, u_max: float = 3.0,
                     v_max: float = 2.0, w_goal: float = 1.0, w_u: float = 0.1, jit: bool | None = None,
                     name: str = "interacting_game") -> InteractingGame:
    """Build the two-player collision-avoidance game's KKT MCP once (see the module doc)."""
    N = horizon
    theta = ca.SX.sym("theta", 14)
    q0 = [theta[0:4], theta[4:8]]
    goal = [theta[8:10], theta[10:12]]
    a = [theta[12], theta[13]]
    xs = [ca.SX.sym(f"x{i + 1}", 6 * N) for i in range(2)]
    U = [ca.reshape(x[: 2 * N], 2, N) for x in xs]
    Q = [ca.reshape(x[2 * N:], 4, N) for x in xs]
    costs, hs, gs = [], [], []
    for i in range(2):
        h, g, J = [], [], 0
        prev = q0[i]
        for k in range(N):
            u, q = U[i][:, k], Q[i][:, k]
            pred = ca.vertcat(prev[:2] + dt * prev[2:] + 0.5 * dt ** 2 * u, prev[2:] + dt * u)
            h.append(q - pred)
            g += [u - u_max, -u - u_max, ca.sumsqr(q[2:]) - v_max ** 2]
            J += w_goal * ca.sumsqr(q[:2] - goal[i]) + w_u * ca.sumsqr(u)
            prev = q
        costs.append(J)
        hs.append(ca.vertcat(*h))
        gs.append(ca.vertcat(*g))
    s = ca.vertcat(*[d_safe ** 2 - ca.sumsqr(Q[0][:2, k] - Q[1][:2, k]) for k in range(N)])
    mus = [ca.SX.sym(f"mu{i + 1}", hs[i].numel()) for i in range(2)]
    lams = [ca.SX.sym(f"lam{i + 1}", gs[i].numel()) for i in range(2)]
    sigma = ca.SX.sym("sigma", N)
    grads = []
    for i in range(2):
        L = costs[i] + ca.dot(mus[i], hs[i]) + ca.dot(lams[i], gs[i]) + ca.dot(a[i] * sigma, s)
        grads.append(ca.gradient(L, xs[i]))
    z = ca.vertcat(*xs, *mus, *lams, sigma)
    F = ca.vertcat(*grads, *hs, -gs[0], -gs[1], -s)
    n_free = 2 * 6 * N + 2 * hs[0].numel()
    lb = np.concatenate([np.full(n_free, -np.inf), np.zeros(z.numel() - n_free)])
    mcp = ParametricMCP(F, z, theta, lb=lb, ub=np.inf, name=name, jit=jit)
    return InteractingGame(mcp=mcp, horizon=N, dt=dt, d_safe=d_safe, n_x=6 * N,
                           n_mu=hs[0].numel(), n_lam=gs[0].numel())
