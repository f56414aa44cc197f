"""The parametric mixed complementarity problem: ``lb <= z <= ub  ⟂  F(z; theta)``.

Find ``z`` with ``lb <= z <= ub`` such that, for every component ``j``,

    z_j = lb_j  =>  F_j >= 0,     lb_j < z_j < ub_j  =>  F_j = 0,     z_j = ub_j  =>  F_j <= 0.

:class:`ParametricMCP` builds ``F``, its sparse Jacobian ``dF/dz`` (fixed CSC pattern, the
diagonal always included) and ``dF/dtheta`` ONCE from CasADi expressions, as CasADi
``Function`` s called through preallocated buffers (one call plus an array copy per
evaluation). Changing ``theta`` never rebuilds or recompiles anything. Optionally the
functions are compiled to C (``jit``; by default when that pays, see :mod:`.jit`).

Example (PATH's 4x4 LCP)::

    mcp = ParametricMCP.linear(M, q, lb=0)
    res = mcp.solve()            # res.z ~ (2.8, 0, 0.8, 1.2)
"""
from __future__ import annotations

import time
from typing import Callable

import casadi as ca
import numpy as np
import scipy.sparse as sp

from .buffered import BufferedFunction
from .jit import BackgroundCompile, compile_functions, jit_mode, library_path, safe_cache
from .solvers import MCPResult, compiled_newton, natural_residual, solve_mcp
from .solvers.base import check_bounds, check_point
from .solvers.linalg import _pattern_for
from .solvers.semismooth_newton import fischer_burmeister_casadi


class _BoundResidual:
    """``F`` with ``theta`` fixed: ``fun(z)`` gives ``F(z)``; ``fun.fischer_burmeister(z)``
    gives ``(F, Phi, da, db)`` of the MCP's own ``bounds`` in one evaluation (the
    semismooth Newton's fast path, see :func:`~.solvers.semismooth_newton.fischer_burmeister_casadi`)."""

    def __init__(self, fn: BufferedFunction, lb: np.ndarray, ub: np.ndarray, compiled_newton=None):
        self._fn = fn
        self.bounds = (lb, ub)
        #: The MCP's compiled Newton loop (:class:`~.solvers.compiled_newton.CompiledNewton`) or ``None``.
        self.compiled_newton = compiled_newton

    @property
    def theta(self) -> np.ndarray:
        """The fixed ``theta`` (the bound buffer)."""
        return self._fn.inputs[1]

    def __call__(self, z: np.ndarray) -> np.ndarray:
        return self._fn(z)

    def fischer_burmeister(self, z: np.ndarray) -> tuple[np.ndarray, ...]:
        return self._fn.all_outputs(z)


class _BoundJacobian:
    """``dF/dz`` with ``theta`` fixed: ``jac(z)`` gives CSC, ``jac.values(z)`` only its
    nonzeros on the fixed pattern ``(indptr, indices)`` and ``jac.scaled_values(z, r, d)``
    those of ``diag(r) dF/dz + diag(d)`` (the solvers' fast paths)."""

    def __init__(self, fn: BufferedFunction, indptr: np.ndarray, indices: np.ndarray):
        self._fn = fn
        self.indptr, self.indices = indptr, indices
        self.n = indptr.size - 1
        self._ones, self._zeros = np.ones(self.n), np.zeros(self.n)

    def scaled_values(self, z: np.ndarray, r: np.ndarray, d: np.ndarray) -> np.ndarray:
        self._fn.inputs[2][:] = r
        self._fn.inputs[3][:] = d
        return self._fn(z)

    def values(self, z: np.ndarray) -> np.ndarray:
        return self.scaled_values(z, self._ones, self._zeros)

    def __call__(self, z: np.ndarray) -> sp.csc_matrix:
        return sp.csc_matrix((self.values(z), self.indices, self.indptr), shape=(self.n, self.n))


class ParametricMCP:
    """Box MCP ``lb <= z <= ub ⟂ F(z; theta)`` built once from CasADi expressions.

    Parameters
    ----------
    F, z : CasADi column expressions of equal length ``n``; ``z`` purely symbolic.
    theta : symbolic parameter column (``n_theta`` entries) or ``None``.
    lb, ub : bounds (``None`` = unbounded; scalars broadcast; ``-inf``/``inf`` allowed).
    name : a name for the CasADi functions (and compiled artefacts).
    jit : compile ``F`` and ``dF/dz`` (what the solvers call) to C, cached on disk.
        ``True``: now, whatever the size (``RuntimeError`` if compiling fails); ``False``:
        never (CasADi's virtual machine); ``None`` (default): as :func:`jit_mode` says --
        mid-sized problems now (the 50-variable lane change, 11k instructions: Jacobian
        2.2 us compiled vs 60 us, a one-time 2-4 s compile), large ones in the background
        (:class:`BackgroundCompile`; the racing game, 140k instructions: Jacobian 81 us vs
        650 us after a one-time ~1 min compile) while the virtual machine serves the solves
        until the library is ready; a failed compile silently keeps the virtual machine.
        :attr:`compiled` says which one runs; :meth:`wait_compiled` blocks for it.

    Evaluation is not thread-safe (one set of buffers per instance).
    """

    def __init__(self, F, z, theta=None, lb=None, ub=None, *, name: str = "mcp", jit: bool | None = None):
        if not isinstance(z, (ca.SX, ca.MX)) or not z.is_column() or not z.is_valid_input():
            raise ValueError("z must be a purely symbolic CasADi column (e.g. ca.SX.sym('z', n))")
        if theta is None:
            theta = type(z).sym("theta", 0)
        if not isinstance(theta, (ca.SX, ca.MX)) or not theta.is_column() or not theta.is_valid_input():
            raise ValueError("theta must be a purely symbolic CasADi column or None")
        F = type(z)(F) if not isinstance(F, (ca.SX, ca.MX)) else F
        if not F.is_column() or F.numel() != z.numel():
            raise ValueError(f"F must be a column with as many entries as z ({z.numel()}), got shape {F.shape}")
        if not name.isidentifier():
            raise ValueError(f"name must be an identifier, got {name!r}")
        self.n = z.numel()
        self.n_theta = theta.numel()
        self.lb, self.ub = check_bounds(lb, ub, self.n)
        self.name = name
        J = ca.jacobian(F, z)
        pattern = J.sparsity() + ca.Sparsity.diag(self.n)
        J = ca.project(J, pattern)
        P = ca.jacobian(F, theta)
        F = ca.densify(F)
        # the solvers' matrices diag(r) J + diag(d) in one evaluation, and F with its
        # Fischer-Burmeister values: the same arithmetic as the numpy paths they replace
        r, d = type(z).sym("r", self.n), type(z).sym("d", self.n)
        scaled = ca.project(J * ca.repmat(r, 1, self.n) + ca.diag(d), pattern)
        functions = [ca.Function(f"{name}_F", [z, theta], [F, *fischer_burmeister_casadi(z, F, self.lb, self.ub)]),
                     ca.Function(f"{name}_J", [z, theta, r, d], [scaled]),
                     ca.Function(f"{name}_P", [z, theta], [P])]
        self.compiled, self._background = False, None
        self._library = None  # the compiled F and dF/dz's library, once they are compiled
        self._newton, self._newton_build = None, None  # the compiled Newton loop, its background compile
        mode = "now" if jit else (jit_mode(functions[:2]) if jit is None else None)
        if mode == "now":
            try:
                cache = safe_cache()
                self._library = library_path(functions[:2], name, directory=cache) if cache else None
                functions[:2] = compile_functions(functions[:2], name)
                self.compiled = True
            except (RuntimeError, OSError):  # the compiler failed, or no cache to write to
                self._library = None
                if jit:
                    raise
        elif mode == "background":
            self._background = BackgroundCompile(functions[:2], name)
        self._built_late = mode == "background"  # (then the compiled loop is built in the background too)
        self._F, self._J, self._P = (BufferedFunction(f) for f in functions)
        self._adopt_compiled()
        self._J_indptr = np.asarray(pattern.colind(), dtype=np.int32)
        self._J_indices = np.asarray(pattern.row(), dtype=np.int32)
        sP = P.sparsity()
        self._P_indptr = np.asarray(sP.colind(), dtype=np.int32)
        self._P_indices = np.asarray(sP.row(), dtype=np.int32)
        self._raw = None
        self._bound = None  # the latest (F, J, loop) and their bound wrappers (see _bind)

    def _adopt_compiled(self) -> None:
        """Switch ``F`` and ``dF/dz`` to the background-compiled library once it is ready."""
        if self._background is None:
            return
        functions = self._background.poll()
        if functions is not None:
            self._F, self._J = BufferedFunction(functions[0]), BufferedFunction(functions[1])
            self._library = self._background.lib
            self.compiled, self._background = True, None
        elif self._background.failed:
            self._background = None

    def _compiled_newton(self, wait: bool = False):
        """The compiled Newton loop (:mod:`.solvers.compiled_newton`) once the MCP is compiled and its
        Newton matrix is factorized by sparse QR, else ``None``. Its library is built now for an MCP
        compiled now, in the background for one compiled in the background (``wait``: wait for it);
        a failed build leaves the Python loop."""
        if not compiled_newton.enabled():
            return None
        if self._newton is not None or self._library is None:
            return self._newton
        try:
            if self._newton_build is None:
                pattern = _pattern_for(self.n, self._J_indptr, self._J_indices, "auto")
                if pattern.kind != "qr" or pattern.merge is not None:
                    self._library = None  # no compiled loop for this MCP
                    return None
                self._qr = pattern.qr
                self._newton_build = compiled_newton.build_in_background(self._qr) if self._built_late \
                    else compiled_newton.build_now(self._qr)
            build = self._newton_build
            if isinstance(build, BackgroundCompile):
                while wait and build.poll() is None and not build.failed:
                    time.sleep(0.2)
                if build.poll() is None:
                    if build.failed:
                        self._library = None
                    return None
                loop_library = build.lib
            else:
                loop_library = build
            if loop_library is None:
                self._library = None
                return None
            self._newton = compiled_newton.CompiledNewton(
                loop_library, self._library, self._F.fn.name(), self._J.fn.name(), self._qr,
                self._J_indptr, self._J_indices, self.n_theta, self.lb, self.ub)
        except (RuntimeError, OSError, ValueError):
            self._library = None  # the compiled loop is unavailable: the Python loop stays
        return self._newton

    @property
    def compiling(self) -> bool:
        """Whether a background compile is still on its way (:attr:`compiled` is ``False`` meanwhile)."""
        self._adopt_compiled()
        return self._background is not None

    def wait_compiled(self, timeout: float = 600.0, poll: float = 0.5) -> bool:
        """Wait up to ``timeout`` s for a background compile; returns :attr:`compiled`."""
        deadline = time.monotonic() + timeout
        self._adopt_compiled()
        while self._background is not None and time.monotonic() < deadline:
            time.sleep(poll)
            self._adopt_compiled()
        self._compiled_newton(wait=True)
        return self.compiled

    # -- construction from numpy -------------------------------------------------------------
    @classmethod
    def from_functions(cls, F: Callable[[np.ndarray], np.ndarray],
                       J: Callable[[np.ndarray], "np.ndarray | sp.spmatrix"], lb, ub, *,
                       n: int | None = None) -> "ParametricMCP":
        """A raw MCP without parameters from numpy callables ``F(z) -> (n,)`` and
        ``J(z) -> (n, n)`` (dense or sparse). ``n`` defaults to the length of the bounds."""
        if n is None:
            n = max(np.size(lb), np.size(ub))
        self = cls.__new__(cls)
        self.n, self.n_theta, self.name, self.compiled, self._background = int(n), 0, "mcp", False, None
        self.lb, self.ub = check_bounds(lb, ub, self.n)
        self._raw = (F, J)
        return self

    @classmethod
    def linear(cls, M, q, lb=None, ub=None) -> "ParametricMCP":
        """The (box-)LCP ``lb <= z <= ub ⟂ M z + q`` (``M`` dense or sparse ``(n, n)``)."""
        q = np.asarray(q, dtype=float).reshape(-1)
        n = q.size
        M = sp.coo_matrix(M, dtype=float)
        if M.shape != (n, n):
            raise ValueError(f"M must be ({n}, {n}) to match q, got {M.shape}")
        if not (np.all(np.isfinite(M.data)) and np.all(np.isfinite(q))):
            raise ValueError("M and q must be finite")
        diag = np.arange(n)
        Mc = sp.csc_matrix((np.concatenate([M.data, np.zeros(n)]),
                            (np.concatenate([M.row, diag]), np.concatenate([M.col, diag]))), shape=(n, n))
        Mc.sum_duplicates()  # explicit zero diagonal kept: a fixed pattern for the solvers
        return cls.from_functions(lambda z: Mc @ z + q, lambda z: Mc, lb, ub, n=n)

    # -- evaluation -----------------------------------------------------------------------
    def _theta(self, theta) -> np.ndarray:
        if theta is None:
            if self.n_theta:
                raise ValueError(f"this MCP has {self.n_theta} parameters: theta is required")
            return np.zeros(0)
        return check_point(theta, self.n_theta, "theta")

    def _bind(self, theta) -> tuple[Callable, Callable]:
        """``(fun, jac)`` of ``z`` alone, with ``theta`` fixed (checked once)."""
        th = self._theta(theta)
        if self._raw is not None:
            F, J = self._raw
            return (lambda z: np.asarray(F(z), dtype=float).reshape(-1)), J
        self._F.inputs[1][:] = th
        self._J.inputs[1][:] = th
        functions = (self._F, self._J, self._compiled_newton())
        if self._bound is None or any(a is not b for a, b in zip(functions, self._bound[0])):
            # (the wrappers hold no state of their own: built again only when a compiled
            # library replaced the functions)
            self._bound = (functions, _BoundResidual(self._F, self.lb, self.ub, functions[2]),
                           _BoundJacobian(self._J, self._J_indptr, self._J_indices))
        return self._bound[1], self._bound[2]

    def residual(self, z, theta=None) -> np.ndarray:
        """``F(z; theta)``, shape ``(n,)``."""
        fun, _ = self._bind(theta)
        return fun(check_point(z, self.n, "z"))

    def jacobian(self, z, theta=None) -> sp.csc_matrix:
        """``dF/dz`` at ``(z, theta)``: CSC, the same pattern every call (diagonal included)."""
        _, jac = self._bind(theta)
        return sp.csc_matrix(jac(check_point(z, self.n, "z")))

    def parameter_jacobian(self, z, theta=None) -> sp.csc_matrix:
        """``dF/dtheta`` at ``(z, theta)``, CSC of shape ``(n, n_theta)`` (for sensitivities)."""
        if self._raw is not None:
            return sp.csc_matrix((self.n, 0))
        z = check_point(z, self.n, "z")
        self._P.inputs[1][:] = self._theta(theta)
        return sp.csc_matrix((self._P(z), self._P_indices, self._P_indptr), shape=(self.n, self.n_theta))

    def natural_residual(self, z, theta=None) -> float:
        """``||z - clip(z - F(z; theta), lb, ub)||_inf``: zero exactly at solutions."""
        z = check_point(z, self.n, "z")
        return natural_residual(z, self.residual(z, theta), self.lb, self.ub)

    # -- solving --------------------------------------------------------------------------
    def solve(self, theta=None, z0=None, *, method: str = "auto", tol: float = 1e-8, max_iter: int = 500,
              time_limit: float = 10.0, warm_start: bool = False, **options) -> MCPResult:
        """Solve for ``z`` at parameters ``theta`` from ``z0`` (default: zeros, a cold start).

        ``warm_start=True`` says ``z0`` is near a solution (e.g. the previous MPC solution,
        shifted): the fast Newton method goes first. See :func:`~.solvers.solve_mcp` for
        ``method``, ``tol`` (natural residual, inf-norm), ``max_iter``, ``time_limit`` (s)
        and ``options``. Raises ``ValueError`` on bad ``theta``/``z0``; solver failures come
        back as ``converged=False`` with a ``status``.
        """
        if z0 is None:
            if warm_start:
                raise ValueError("warm_start=True needs z0")
            z0 = np.zeros(self.n)
        z0 = check_point(z0, self.n, "z0")
        self._adopt_compiled()
        fun, jac = self._bind(theta)
        return solve_mcp(fun, jac, self.lb, self.ub, z0, method=method, tol=tol, max_iter=max_iter,
                         time_limit=time_limit, warm_start=warm_start, **options)
