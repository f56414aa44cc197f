"""The GNEP builder: players, costs, private and shared constraints -> one parametric MCP.

Conventions (the paper's): every inequality is ``<= 0``; player ``i`` minimizes ``J_i(x)``
over its own variables ``x^i`` subject to private equalities ``h_i(x^i) = 0``, private
inequalities ``g_i(x^i) <= 0``, per-entry bounds ``lb_i <= x^i <= ub_i`` and the shared
inequalities ``s(x) <= 0``, which every player owns. Each player prices the shared rows with
``A_i sigma`` (one common ``sigma``, :mod:`gne_racing_env.games.factors`).

The MCP (built lazily ONCE, at the first solve) stacks, with
``L_i = J_i + mu_i' h_i + lambda_i' g_i + (A_i sigma)' s``::

    z     = [x^1 .. x^M,  mu_1 .. mu_M,  lambda_1 .. lambda_M,  sigma]
    F(z)  = [grad_{x^i} L_i (i = 1..M),  h_1 .. h_M,  -g_1 .. -g_M,  -s]
    bounds: x^i in [lb_i, ub_i] (box bounds need no multipliers: at a bound, the sign of
            grad L_i is the bound's multiplier), mu free, lambda >= 0, sigma >= 0
    theta = [user parameters in the order added,  diag(A_1) .. diag(A_M)]

so new parameter values and new factors never rebuild anything. Adding players, costs,
constraints, bounds or parameters after a solve drops the compiled MCP; the next solve
rebuilds it (and a :class:`Solution` of the old layout can no longer warm-start).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import casadi as ca
import numpy as np

from ..checks import positive_int
from . import branches, certificate
from .factors import FactorSpec, factor_matrix
from .mcp import ParametricMCP

#: Initial value of the inequality and shared multipliers in a cold start.
COLD_DUAL = 0.1


@dataclass(frozen=True)
class Solution:
    """One solve of a :class:`GNEP` for given factors and parameters.

    ``x[player]`` are the player's variables; ``sigma`` the common shared multiplier (one per
    shared row); ``multipliers[player] = A_i sigma`` the player's effective shared multipliers;
    ``equality_multipliers``/``inequality_multipliers`` the private ``mu_i``/``lambda_i``.
    ``residual`` is the MCP natural residual (inf-norm) at the returned point, ``solve_time``
    wall seconds. ``factors`` and ``params`` record the inputs (factor entries per shared row).
    ``stages``: every solver stage the solve ran (:attr:`~.solvers.base.MCPResult.stages`).
    """

    x: dict[str, np.ndarray]
    sigma: np.ndarray
    multipliers: dict[str, np.ndarray]
    equality_multipliers: dict[str, np.ndarray]
    inequality_multipliers: dict[str, np.ndarray]
    factors: dict[str, np.ndarray]
    params: dict[str, np.ndarray]
    converged: bool
    status: str
    residual: float
    iterations: int
    solve_time: float
    method: str
    stages: tuple = ()


@dataclass(frozen=True)
class PlayerProblem:
    """One player's declared problem: ``min cost(x, others, params)`` over ``x`` subject to
    ``equalities == 0``, ``inequalities <= 0`` and ``lb <= x <= ub`` (SX expressions)."""

    name: str
    x: ca.SX
    cost: ca.SX | None
    equalities: tuple
    inequalities: tuple
    lb: np.ndarray
    ub: np.ndarray


@dataclass
class _Player:
    name: str
    x: ca.SX
    n: int  # entries of x
    cost: ca.SX | None = None
    equalities: list[ca.SX] = field(default_factory=list)
    inequalities: list[ca.SX] = field(default_factory=list)
    lb: np.ndarray = None
    ub: np.ndarray = None


@dataclass
class _Compiled:
    """Everything built once from the symbolic game (see the module docstring)."""

    mcp: object  # ParametricMCP
    n_x: list[int]
    n_eq: list[int]
    n_ineq: list[int]
    n_shared: int
    x_sym: ca.SX
    p_sym: ca.SX
    costs: ca.Function        # (x, p) -> [J_1 .. J_M]
    violation: ca.Function    # (x, p) -> max constraint violation (h, g, s, bounds)
    lb: np.ndarray
    ub: np.ndarray
    slices: dict = field(init=False)  # blocks of z: per player "x", "mu", "lam"; then "sigma"

    def __post_init__(self):
        o = 0
        self.slices = {"x": [], "mu": [], "lam": []}
        for key, sizes in (("x", self.n_x), ("mu", self.n_eq), ("lam", self.n_ineq)):
            for n in sizes:
                self.slices[key].append(slice(o, o + n))
                o += n
        self.slices["sigma"] = slice(o, o + self.n_shared)


class GNEP:
    """A generalized Nash equilibrium problem with shared constraints, built symbolically.

    >>> game = GNEP()
    >>> x = game.add_player("P1", 1); y = game.add_player("P2", 1)
    >>> game.set_cost("P1", (x - 1) ** 2); game.set_cost("P2", (y - 0.5) ** 2)
    >>> game.add_shared_constraint(x + y - 1)
    >>> sol = game.solve(factors={"P1": 1.0, "P2": 3.0})     # x = 1 - a/2, a = 1/4

    ``jit`` is :class:`~.mcp.ParametricMCP`'s: compile the MCP's ``F`` and Jacobian to C
    (``None``: when it pays, large problems in the background).
    """

    def __init__(self, jit: bool | None = None):
        self.jit = jit
        self._players: dict[str, _Player] = {}
        self._params: dict[str, ca.SX] = {}
        self._param_sizes: dict[str, int] = {}  # (ints: the hot paths ask CasADi nothing)
        self._shared: list[ca.SX] = []
        self._n_shared = 0
        self._compiled: _Compiled | None = None
        self._derived: dict = {}  # artefacts built from the declaration (see derived)
        self._last_solve: tuple | None = None  # (problem, Solution) of the latest converged solve

    # ----------------------------------------------------------------- declaration
    @property
    def players(self) -> list[str]:
        """Player names in the order added (the order of ``z`` and of the factor entries)."""
        return list(self._players)

    @property
    def parameters(self) -> dict[str, int]:
        """Parameter name -> size, in the order added."""
        return dict(self._param_sizes)

    @property
    def n_shared(self) -> int:
        """Number of shared rows (entries of ``sigma``)."""
        return self._n_shared

    def player_problem(self, player: str) -> PlayerProblem:
        """Player ``player``'s own optimization problem as declared (its variables, cost,
        private constraints and bounds); the shared rows are :meth:`shared_rows`."""
        p = self._player(player)
        return PlayerProblem(p.name, p.x, p.cost, tuple(p.equalities), tuple(p.inequalities), p.lb, p.ub)

    def shared_rows(self) -> ca.SX:
        """Every shared constraint row ``s(x) <= 0`` in one SX column (empty if none)."""
        return ca.vertcat(*self._shared) if self._shared else ca.SX(0, 1)

    def derived(self, key: str, build):
        """``build()`` cached under ``key`` until the game's declaration changes (used by the
        certificate's best-response NLPs, built once per game)."""
        if key not in self._derived:
            self._derived[key] = build()
        return self._derived[key]

    def variables(self, player: str) -> ca.SX:
        """The player's variables (SX column)."""
        return self._player(player).x

    def parameter(self, name: str) -> ca.SX:
        """The parameter's symbol (SX column)."""
        if name not in self._params:
            raise KeyError(f"unknown parameter {name!r}; parameters are {list(self._params)}")
        return self._params[name]

    def add_player(self, name: str, n: int) -> ca.SX:
        """Add player ``name`` with ``n`` variables and return them as an SX column."""
        if not isinstance(name, str) or not name:
            raise ValueError(f"player name must be a non-empty string, got {name!r}")
        if name in self._players:
            raise ValueError(f"player {name!r} already exists")
        n = positive_int(f"size of player {name!r}", n)
        x = ca.SX.sym(name, n)
        self._players[name] = _Player(name, x, n, lb=np.full(n, -np.inf), ub=np.full(n, np.inf))
        self._invalidate()
        return x

    def add_parameter(self, name: str, n: int = 1) -> ca.SX:
        """Add a runtime parameter of ``n`` entries (values given at every solve)."""
        if not isinstance(name, str) or not name:
            raise ValueError(f"parameter name must be a non-empty string, got {name!r}")
        if name in self._params:
            raise ValueError(f"parameter {name!r} already exists")
        n = positive_int(f"size of parameter {name!r}", n)
        p = ca.SX.sym(name, n)
        self._params[name] = p
        self._param_sizes[name] = n
        self._invalidate()
        return p

    def set_cost(self, player: str, expr) -> None:
        """Player's scalar cost ``J_i``; may depend on every player's variables and the parameters."""
        p = self._player(player)
        expr = self.expression(expr, f"cost of {player!r}", self._all_symbols())
        if expr.shape != (1, 1):
            raise ValueError(f"cost of {player!r} must be scalar, got shape {expr.shape}")
        p.cost = expr
        self._invalidate()

    def add_constraint(self, player: str, g) -> None:
        """Private inequality ``g_i(x^i) <= 0`` (owner's variables and parameters only)."""
        p = self._player(player)
        self._private(p, g, "inequality", p.inequalities)

    def add_equality(self, player: str, h) -> None:
        """Private equality ``h_i(x^i) = 0`` (owner's variables and parameters only)."""
        p = self._player(player)
        self._private(p, h, "equality", p.equalities)

    def add_shared_constraint(self, s) -> None:
        """Shared inequality ``s(x) <= 0`` (vector allowed), owned by every player; one ``sigma`` per row."""
        expr = ca.vec(self.expression(s, "shared constraint", self._all_symbols()))
        if expr.numel():
            self._shared.append(expr)
            self._n_shared += expr.numel()
            self._invalidate()

    def add_bounds(self, player: str, lb=-np.inf, ub=np.inf) -> None:
        """Per-entry bounds ``lb <= x^i <= ub`` (scalars broadcast, +-inf allowed).

        They become box bounds of the MCP on those entries, with no extra multipliers.
        Repeated calls intersect. ``ValueError`` on NaN, a wrong length, or an empty box.
        """
        p = self._player(player)
        n = p.n
        lo, hi = (_vector(v, n, f"bound of {player!r}", broadcast=True) for v in (lb, ub))
        if np.isnan(lo).any() or np.isnan(hi).any():
            raise ValueError(f"bounds of {player!r} contain NaN")
        lo, hi = np.maximum(p.lb, lo), np.minimum(p.ub, hi)
        if np.any(lo > hi):
            j = int(np.flatnonzero(lo > hi)[0])
            raise ValueError(f"empty box for {player!r} entry {j}: lb {lo[j]} > ub {hi[j]}")
        if np.any(lo == np.inf) or np.any(hi == -np.inf):
            raise ValueError(f"bounds of {player!r}: lb must be < +inf and ub > -inf")
        p.lb, p.ub = lo, hi
        self._invalidate()

    # ----------------------------------------------------------------- solving
    def solve(self, factors: FactorSpec | None = None, params: Mapping | None = None,
              initial_guess=None, *, method: str = "auto", tol: float = 1e-8,
              max_iter: int | None = None, time_limit: float | None = None,
              warm_newton_iter: int | None = None, fallbacks: bool = True) -> Solution:
        """Solve for the GNE with the given factors (default all ones: normalized).

        ``initial_guess``: ``None`` (cold start: x = 0 clipped into its bounds, mu = 0,
        lambda = sigma = ``COLD_DUAL``), a previous :class:`Solution` of this game (primal and
        dual warm start), or a dict ``{player: array}`` (primal start; other players and the
        duals as in a cold start). A failed solve is reported through ``converged``/``status``,
        never raised; bad input raises ``ValueError``/``KeyError``. ``warm_newton_iter``,
        ``fallbacks``: see :func:`~.solvers.solve_mcp` (a warm start's capped first Newton stage;
        ``auto`` without its fallback stages).

        The same problem twice in a row (the same ``theta``, start and options, e.g. two agents
        with the same beliefs planning from the same states) is solved once: the second call
        returns the first's converged :class:`Solution` (the time limit is not part of the
        problem; ``solve_time`` is the first call's): a second solve would repeat the first's
        computation.
        """
        c = self.compiled()
        theta, fac, par = self._theta(factors, params)
        z0, warm = self._initial_point(initial_guess)
        options = {"tol": tol}
        if max_iter is not None:
            options["max_iter"] = max_iter
        if warm_newton_iter is not None:
            options["warm_newton_iter"] = warm_newton_iter
        if not fallbacks:
            options["fallbacks"] = False
        problem = (theta, z0, warm, method, tuple(sorted(options.items())), c.mcp.compiled)
        if self._last_solve is not None and _same_problem(self._last_solve[0], problem):
            return self._last_solve[1]
        if time_limit is not None:
            options["time_limit"] = time_limit
        res = c.mcp.solve(theta, z0=z0, method=method, warm_start=warm, **options)
        sol = self._solution(res, fac, par)
        self._last_solve = (problem, sol) if sol.converged else None
        return sol

    def unsolved(self, point: Solution, status: str, factors: FactorSpec | None = None,
                 params: Mapping | None = None, stages: tuple = (), solve_time: float = 0.0) -> Solution:
        """``point`` reported as a failed solve (``converged=False``, ``status``) of these factors
        and params, without running the solver: for a caller that already knows no solve can
        succeed, e.g. a start NLP that proved the constraints infeasible. ``stages``: what ran."""
        _, fac, par = self._theta(factors, params)
        return replace(point, multipliers={n: fac[n] * point.sigma for n in self.players}, factors=fac, params=par,
                       converged=False, status=status, residual=np.inf, iterations=0, solve_time=solve_time,
                       method="none", stages=tuple(stages))

    def trace(self, factors_list, params=None, initial_guess=None, **options) -> list[Solution]:
        """Continuation along a sequence of factors; see :func:`gne_racing_env.games.branches.trace`."""
        return branches.trace(self, factors_list, params=params, initial_guess=initial_guess, **options)

    def verify(self, sol: Solution, tol: float = 1e-6):
        """Best-response certificate; see :func:`gne_racing_env.games.certificate.verify`."""
        return certificate.verify(self, sol, tol=tol)

    def costs(self, sol: Solution) -> dict[str, float]:
        """Every player's cost ``J_i`` at ``sol.x`` (with ``sol.params``)."""
        c = self.compiled()
        values = np.asarray(c.costs(self.pack_x(sol.x), self.pack_params(sol.params))).reshape(-1)
        return {name: float(v) for name, v in zip(self._players, values)}

    # ----------------------------------------------------------------- packing
    def compiled(self) -> _Compiled:
        """The compiled MCP and helper functions (built on first use)."""
        if self._compiled is None:
            self._compiled = self._build()
        return self._compiled

    def pack_x(self, x: Mapping[str, np.ndarray]) -> np.ndarray:
        """Stack ``{player: array}`` into the joint ``x`` (game order); every player required."""
        parts = []
        for name, p in self._players.items():
            if name not in x:
                raise KeyError(f"missing variables of player {name!r}")
            parts.append(_vector(x[name], p.n, f"variables of {name!r}"))
        unknown = set(x) - set(self._players)
        if unknown:
            raise KeyError(f"unknown players {sorted(unknown)}; players are {self.players}")
        return np.concatenate(parts) if parts else np.zeros(0)

    def pack_params(self, params: Mapping | None) -> np.ndarray:
        """Validate ``{name: value}`` and stack it in declaration order (``KeyError``/``ValueError``)."""
        params = {} if params is None else params
        if not isinstance(params, Mapping):
            raise ValueError(f"params must be a dict name -> value, got {type(params).__name__}")
        unknown = params.keys() - self._param_sizes.keys()
        if unknown:
            raise KeyError(f"unknown parameters {sorted(unknown)}; parameters are {list(self._params)}")
        parts = []
        for name, n in self._param_sizes.items():
            if name not in params:
                raise KeyError(f"missing value of parameter {name!r}")
            parts.append(_vector(params[name], n, f"parameter {name!r}"))
        packed = np.concatenate(parts) if parts else np.zeros(0)
        if not np.isfinite(packed).all():
            name = next(name for name, v in zip(self._params, parts) if not np.isfinite(v).all())
            raise ValueError(f"parameter {name!r} must be finite, got {params[name]!r}")
        return packed

    def pack(self, sol: Solution) -> np.ndarray:
        """The MCP vector ``z`` of a solution (its ``x`` and duals, in this game's layout)."""
        c = self.compiled()
        parts = [self.pack_x(sol.x)]
        for key, sizes in (("equality_multipliers", c.n_eq), ("inequality_multipliers", c.n_ineq)):
            duals = getattr(sol, key)
            for name, n in zip(self._players, sizes):
                if name not in duals:
                    raise ValueError(f"solution lacks {key} of {name!r}: not from this game")
                parts.append(_vector(duals[name], n, f"{key} of {name!r}"))
        parts.append(_vector(sol.sigma, c.n_shared, "sigma"))
        return np.concatenate(parts)

    def theta(self, sol: Solution) -> np.ndarray:
        """The MCP parameter vector ``theta`` of a solution's params and factors."""
        return self._theta(sol.factors, sol.params)[0]

    def theta_slices(self) -> dict[str, slice]:
        """Where each parameter and the factor block (key ``"factors"``) sit in ``theta``."""
        out, o = {}, 0
        for name, n in self._param_sizes.items():
            out[name] = slice(o, o + n)
            o += n
        out["factors"] = slice(o, o + len(self._players) * self.n_shared)
        return out

    # ----------------------------------------------------------------- internals
    def _player(self, name: str) -> _Player:
        if name not in self._players:
            raise KeyError(f"unknown player {name!r}; players are {self.players}")
        return self._players[name]

    def _invalidate(self) -> None:
        self._compiled = None
        self._derived = {}
        self._last_solve = None

    def _all_symbols(self) -> list[ca.SX]:
        return [p.x for p in self._players.values()] + list(self._params.values())

    def expression(self, expr, what: str, allowed: list[ca.SX]) -> ca.SX:
        """``expr`` as an SX expression of the ``allowed`` symbols only, else ``ValueError``
        naming ``what`` (e.g. ``"selection objective"``) and the free symbols."""
        if isinstance(expr, ca.MX):
            raise ValueError(f"{what} must be a CasADi SX expression (or a number), not MX")
        try:
            expr = ca.SX(expr)
        except (NotImplementedError, RuntimeError, TypeError):
            raise ValueError(f"{what} must be a CasADi SX expression or a number, got {type(expr).__name__}") from None
        try:
            ca.Function("check", allowed, [expr])
        except RuntimeError:
            raise ValueError(f"{what} depends on symbols that are not allowed here "
                             f"(free variables: {_free_names(expr, allowed)})") from None
        return expr

    def _private(self, p: _Player, expr, kind: str, target: list) -> None:
        expr = ca.vec(self.expression(expr, f"private {kind} of {p.name!r}",
                                       [p.x] + list(self._params.values())))
        if expr.numel():
            target.append(expr)
            self._invalidate()

    def _build(self) -> _Compiled:
        if not self._players:
            raise ValueError("the game has no players")
        for p in self._players.values():
            if p.cost is None:
                raise ValueError(f"player {p.name!r} has no cost (use set_cost)")
        players = list(self._players.values())
        M = len(players)
        s = ca.vertcat(*self._shared) if self._shared else ca.SX(0, 1)
        m0 = s.numel()
        sigma = ca.SX.sym("sigma", m0)
        a = ca.SX.sym("factors", M * m0)
        X = ca.vertcat(*[p.x for p in players])
        P = ca.vertcat(*self._params.values()) if self._params else ca.SX(0, 1)
        grads, hs, gs, mus, lams = [], [], [], [], []
        for i, p in enumerate(players):
            h = ca.vertcat(*p.equalities) if p.equalities else ca.SX(0, 1)
            g = ca.vertcat(*p.inequalities) if p.inequalities else ca.SX(0, 1)
            mu = ca.SX.sym(f"mu_{p.name}", h.numel())
            lam = ca.SX.sym(f"lambda_{p.name}", g.numel())
            L = p.cost + ca.dot(mu, h) + ca.dot(lam, g) + ca.dot(a[i * m0:(i + 1) * m0] * sigma, s)
            grads.append(ca.gradient(L, p.x))
            hs.append(h); gs.append(g); mus.append(mu); lams.append(lam)
        F = ca.vertcat(*grads, *hs, *[-g for g in gs], -s)
        z = ca.vertcat(X, *mus, *lams, sigma)
        theta = ca.vertcat(P, a)
        n_x = [p.x.numel() for p in players]
        n_eq = [h.numel() for h in hs]
        n_ineq = [g.numel() for g in gs]
        lb = np.concatenate([*[p.lb for p in players], np.full(sum(n_eq), -np.inf),
                             np.zeros(sum(n_ineq) + m0)])
        ub = np.concatenate([*[p.ub for p in players], np.full(sum(n_eq) + sum(n_ineq) + m0, np.inf)])
        mcp = ParametricMCP(F, z, theta, lb, ub, jit=self.jit)
        x_lb = np.concatenate([p.lb for p in players])
        x_ub = np.concatenate([p.ub for p in players])
        viol = [ca.fabs(ca.vertcat(*hs)), ca.vertcat(*gs), s,
                ca.DM(x_lb[np.isfinite(x_lb)]) - X[np.flatnonzero(np.isfinite(x_lb)).tolist()],
                X[np.flatnonzero(np.isfinite(x_ub)).tolist()] - ca.DM(x_ub[np.isfinite(x_ub)])]
        stacked = ca.vertcat(*viol, ca.SX(0.0))
        violation = ca.Function("violation", [X, P], [ca.mmax(stacked)])
        costs = ca.Function("costs", [X, P], [ca.vertcat(*[p.cost for p in players])])
        return _Compiled(mcp, n_x, n_eq, n_ineq, m0, X, P, costs, violation, lb, ub)

    def _theta(self, factors, params):
        a = factor_matrix(factors, self.players, self.n_shared)
        p = self.pack_params(params)
        fac = {name: a[i].copy() for i, name in enumerate(self._players)}
        par, o = {}, 0
        for name, n in self._param_sizes.items():
            par[name] = p[o:o + n].copy()
            o += n
        return np.concatenate([p, a.reshape(-1)]), fac, par

    def _initial_point(self, guess) -> tuple[np.ndarray, bool]:
        c = self.compiled()
        if isinstance(guess, Solution):
            return np.clip(self.pack(guess), c.lb, c.ub), True
        sl = c.slices
        z0 = np.zeros(c.lb.size)
        z0[sum(c.n_x) + sum(c.n_eq):] = COLD_DUAL
        if guess is None:
            return np.clip(z0, c.lb, c.ub), False
        if not isinstance(guess, Mapping):
            raise ValueError("initial_guess must be None, a Solution or a dict player -> array")
        unknown = set(guess) - set(self._players)
        if unknown:
            raise KeyError(f"unknown players {sorted(unknown)} in initial_guess; players are {self.players}")
        for i, name in enumerate(self._players):
            if name in guess:
                v = _vector(guess[name], c.n_x[i], f"initial guess of {name!r}")
                if not np.all(np.isfinite(v)):
                    raise ValueError(f"initial guess of {name!r} must be finite")
                z0[sl["x"][i]] = v
        return np.clip(z0, c.lb, c.ub), False

    def _solution(self, res, fac, par) -> Solution:
        c = self.compiled()
        sl = c.slices
        z = np.asarray(res.z, dtype=float).reshape(-1)
        names = self.players
        sigma = z[sl["sigma"]].copy()
        return Solution(
            x={n: z[sl["x"][i]].copy() for i, n in enumerate(names)},
            sigma=sigma,
            multipliers={n: fac[n] * sigma for n in names},
            equality_multipliers={n: z[sl["mu"][i]].copy() for i, n in enumerate(names)},
            inequality_multipliers={n: z[sl["lam"][i]].copy() for i, n in enumerate(names)},
            factors=fac, params=par, converged=bool(res.converged), status=str(res.status),
            residual=float(res.residual), iterations=int(res.iterations),
            solve_time=float(res.solve_time), method=str(res.method), stages=tuple(res.stages))


def _same_problem(a: tuple, b: tuple) -> bool:
    """Whether two solves' ``(theta, z0, warm, method, options, compiled)`` are equal (arrays bitwise)."""
    return all(np.array_equal(x, y) if isinstance(x, np.ndarray) else x == y for x, y in zip(a, b))


def _vector(value, n: int, what: str, broadcast: bool = False) -> np.ndarray:
    """A float vector of ``n`` entries (a copy); a scalar is accepted for ``n == 1`` (any ``n`` if ``broadcast``)."""
    if type(value) is np.ndarray and value.dtype == np.float64 and value.shape == (n,):
        return value.copy()  # the hot path: already a float vector
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{what} must be numeric, got {value!r}") from None
    if arr.ndim == 0 and (broadcast or n == 1):
        return np.full(n, float(arr))
    if arr.size != n or (arr.ndim > 1 and max(arr.shape) != arr.size):
        raise ValueError(f"{what} must have {n} entries, got shape {arr.shape}")
    return arr.reshape(-1).copy()


def _free_names(expr: ca.SX, allowed: Sequence[ca.SX]) -> list[str]:
    known = {str(v) for sym in allowed for v in ca.symvar(sym)}
    return sorted({str(v) for v in ca.symvar(expr)} - known)
