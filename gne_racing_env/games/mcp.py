"""The parametric mixed complementarity problem: ``lb <= z <= ub  ⟂  F(z; theta)``.

Find ``z`` with ``lb <= z <= ub`` such that, for every component ``j``,

    z_j = lb_j  =>  F_j >= 0,     lb_j < z_j < ub_j  =>  F_j = 0,     z_j = ub_j  =>  F_j <= 0.

:class:`ParametricMCP` builds ``F``, its sparse Jacobian ``dF/dz`` (fixed CSC pattern, the
diagonal always included) and ``dF/dtheta`` ONCE from CasADi expressions, as CasADi
``Function`` s called through preallocated buffers (one call plus an array copy per
evaluation). Changing ``theta`` never rebuilds or recompiles anything. Optionally the
functions are compiled to C (``jit``; by default when that pays), cached on disk by a hash
of the generated source.

Example (PATH's 4x4 LCP)::

    mcp = ParametricMCP.linear(M, q, lb=0)
    res = mcp.solve()            # res.z ~ (2.8, 0, 0.8, 1.2)
"""
from __future__ import annotations

import contextlib
import hashlib
import os
import shlex
import shutil
import subprocess
import tempfile
import time
from pathlib import Path
from typing import Callable

import casadi as ca
import numpy as np
import scipy.sparse as sp

from .solvers import MCPResult, natural_residual, solve_mcp
from .solvers.base import check_bounds, check_point

#: Where compiled CasADi functions are cached (override with ``GNE_RACING_CACHE``).
CACHE_DIR = Path(os.environ.get("GNE_RACING_CACHE", Path(tempfile.gettempdir()) / "gne_racing_cache"))


class _BufferedFunction:
    """A CasADi ``Function`` ``(z, theta) -> out`` evaluated through fixed numpy buffers.

    ``out`` holds the output's structural nonzeros (column-major = CSC order). Not
    thread-safe: one instance owns its buffers.
    """

    def __init__(self, fn: ca.Function):
        self.fn = fn
        self.z = np.zeros(fn.nnz_in(0))
        self.theta = np.zeros(fn.nnz_in(1))
        self.out = np.zeros(fn.nnz_out(0))
        self._buf, self._eval = fn.buffer()
        self._buf.set_arg(0, memoryview(self.z))
        self._buf.set_arg(1, memoryview(self.theta))
        self._buf.set_res(0, memoryview(self.out))

    def __call__(self, z: np.ndarray) -> np.ndarray:
        """Output nonzeros at ``z`` with the currently set ``theta`` (a fresh array)."""
        self.z[:] = z
        self._eval()
        return self.out.copy()


class _BoundJacobian:
    """``dF/dz`` with ``theta`` fixed: ``jac(z)`` gives CSC, ``jac.values(z)`` only its
    nonzeros on the fixed pattern ``(indptr, indices)`` (the solvers' fast path)."""

    def __init__(self, fn: _BufferedFunction, indptr: np.ndarray, indices: np.ndarray):
        self.values = fn
        self.indptr, self.indices = indptr, indices
        self.n = indptr.size - 1

    def __call__(self, z: np.ndarray) -> sp.csc_matrix:
        return sp.csc_matrix((self.values(z), self.indices, self.indptr), shape=(self.n, self.n))


def compiler_available() -> bool:
    """Whether a C compiler for :func:`compile_functions` is on ``PATH``."""
    return shutil.which(os.environ.get("CC", "gcc")) is not None


def library_path(functions: list[ca.Function], name: str, flags: tuple[str, ...] = ("-O1",)) -> Path:
    """Where the compiled ``functions`` live in :data:`CACHE_DIR`: keyed by a hash of their
    serialized expression graphs, the compiler flags and the CasADi version."""
    digest = hashlib.sha256(" ".join((ca.__version__, *flags)).encode())
    for f in functions:
        digest.update(f.serialize().encode())
    return CACHE_DIR / f"{name}_{digest.hexdigest()[:20]}.so"


def _write_source(functions: list[ca.Function], lib: Path) -> Path:
    """C source of ``functions`` (common subexpressions eliminated first: ~10% fewer
    operations on the racing game) next to ``lib``; returns its path."""
    cg = ca.CodeGenerator(f"{lib.stem}.c", {"with_header": False})
    for f in functions:
        if f.is_a("SXFunction"):
            ins = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
            f = ca.Function(f.name(), ins, [ca.cse(out) for out in f.call(ins)], f.name_in(), f.name_out())
        cg.add(f)
    CACHE_DIR.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=CACHE_DIR) as tmp:
        cg.generate(tmp + os.sep)
        source = lib.with_suffix(f".{os.getpid()}.c")
        os.replace(Path(tmp, f"{lib.stem}.c"), source)
    return source


def _compile_command(source: Path, lib: Path, flags: tuple[str, ...]) -> tuple[list[str], Path]:
    """The compiler call building ``source`` into a partial file, and that file (renamed to
    ``lib`` when complete, so a library in the cache is always whole)."""
    partial = lib.with_suffix(f".{os.getpid()}.tmp")
    return [os.environ.get("CC", "gcc"), *flags, "-shared", "-fPIC", str(source), "-o", str(partial), "-lm"], partial


def compile_functions(functions: list[ca.Function], name: str, flags: tuple[str, ...] = ("-O1",)) -> list[ca.Function]:
    """The same functions compiled to C and loaded with ``ca.external`` (waits for the compiler).

    The shared library is cached at :func:`library_path`, so the same problem compiles once
    per machine. Raises ``RuntimeError`` when compiling fails.
    """
    lib = library_path(functions, name, flags)
    if not lib.exists():
        source = _write_source(functions, lib)
        cmd, partial = _compile_command(source, lib, flags)
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if proc.returncode != 0:
                raise RuntimeError(f"compiling {name} failed: {proc.stderr.strip()[:500]}")
            os.replace(partial, lib)
        finally:
            source.unlink(missing_ok=True)
            partial.unlink(missing_ok=True)
    return [ca.external(f.name(), str(lib)) for f in functions]


class BackgroundCompile:
    """Compiles ``functions`` to :func:`library_path` in a detached process (it finishes even
    if this one exits; ``flock`` makes the machine's background compiles take turns).

    :meth:`poll` returns the compiled functions once the library exists (else ``None``);
    :attr:`failed` says the compile failed (``<library>.failed``; the compiler's output is
    kept in ``<library>.log``), was killed, or could not start (e.g. an unwritable cache).
    Several processes asking for the same library start one compile between them: the
    first leaves a ``<library>.building`` marker, the others wait for the library.
    """

    #: A marker older than this (s) is left over from a killed compile and is ignored.
    STALE_MARKER = 1800.0

    def __init__(self, functions: list[ca.Function], name: str, flags: tuple[str, ...] = ("-O1",)):
        self.names = [f.name() for f in functions]
        self.lib = library_path(functions, name, flags)
        self.marker, self.log = self.lib.with_suffix(".building"), self.lib.with_suffix(".log")
        self.failed_marker = self.lib.with_suffix(".failed")
        if not (self.lib.exists() or self.failed_marker.exists() or self._building_elsewhere()):
            try:
                self._start(functions, flags)
            except OSError:  # no cache to write to: nothing runs, so `failed` holds
                with contextlib.suppress(OSError):
                    self.marker.unlink()

    def _start(self, functions: list[ca.Function], flags: tuple[str, ...]) -> None:
        source = _write_source(functions, self.lib)
        try:
            fd = os.open(self.marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
        except FileExistsError:  # another process won the race to start it
            source.unlink(missing_ok=True)
            return
        os.close(fd)
        cmd, partial = _compile_command(source, self.lib, flags)
        q = " ".join(map(shlex.quote, cmd))
        partial, lib, marker, failed, log = (shlex.quote(str(p)) for p in (partial, self.lib, self.marker,
                                                                            self.failed_marker, self.log))
        script = (f"if {q}; then mv -f {partial} {lib}; rm -f {log}; else touch {failed}; fi; "
                  f"rm -f {partial} {marker} {shlex.quote(str(source))}")
        lock = shutil.which("flock")
        argv = [lock, str(CACHE_DIR / "compile.lock"), "sh", "-c", script] if lock else ["sh", "-c", script]
        with open(self.log, "w") as log:
            subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             start_new_session=True)

    def _building_elsewhere(self) -> bool:
        try:
            return time.time() - self.marker.stat().st_mtime < self.STALE_MARKER
        except OSError:
            return False

    @property
    def failed(self) -> bool:
        return self.failed_marker.exists() or not (self.lib.exists() or self._building_elsewhere())

    def poll(self) -> list[ca.Function] | None:
        """The compiled functions if the library is ready, else ``None``."""
        if not self.lib.exists():
            return None
        return [ca.external(n, str(self.lib)) for n in self.names]


#: ``jit=None`` compiles ``F`` and ``dF/dz`` right away when together they have this many CasADi
#: instructions (lower, upper): below, compiling saves microseconds per solve for a gcc start;
#: above, the one-time compile grows past a few seconds (~0.25 ms per instruction at ``-O1``).
JIT_INSTRUCTIONS = (2_000, 25_000)
#: Up to this many instructions ``jit=None`` compiles in the background instead (the two-car
#: racing game, ~140k: ~40 s and ~1.4 GB once per machine, then an 8x faster Jacobian).
JIT_BACKGROUND_MAX = 200_000
#: ``GNE_RACING_JIT``: ``auto`` (default, the policy above), ``small`` (never in the
#: background: large problems stay in CasADi's virtual machine) or ``off`` (never compile).
JIT_MODES = ("auto", "small", "off")


def jit_mode(functions: list[ca.Function]) -> str | None:
    """How ``jit=None`` treats ``functions``: ``"now"``, ``"background"`` or ``None`` (CasADi's
    virtual machine). Only SX functions with a C compiler on ``PATH`` are compiled; the sizes
    are :data:`JIT_INSTRUCTIONS` and :data:`JIT_BACKGROUND_MAX`; ``GNE_RACING_JIT`` (one of
    :data:`JIT_MODES`) narrows the policy. Raises ``ValueError`` on an unknown mode."""
    mode = os.environ.get("GNE_RACING_JIT", "auto").strip().lower() or "auto"
    if mode not in JIT_MODES:
        raise ValueError(f"GNE_RACING_JIT must be one of {', '.join(JIT_MODES)}, got {mode!r}")
    if mode == "off" or not all(f.is_a("SXFunction") for f in functions) or not compiler_available():
        return None
    total = sum(f.n_instructions() for f in functions)
    if JIT_INSTRUCTIONS[0] <= total <= JIT_INSTRUCTIONS[1]:
        return "now"
    if mode == "auto" and JIT_INSTRUCTIONS[1] < total <= JIT_BACKGROUND_MAX:
        return "background"
    return None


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
        650 us after a one-time ~40 s compile) while the virtual machine serves the solves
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
        functions = [ca.Function(f"{name}_F", [z, theta], [ca.densify(F)]),
                     ca.Function(f"{name}_J", [z, theta], [J]),
                     ca.Function(f"{name}_P", [z, theta], [P])]
        self.compiled, self._background = False, None
        mode = "now" if jit else (jit_mode(functions[:2]) if jit is None else None)
        if mode == "now":
            try:
                functions[:2] = compile_functions(functions[:2], name)
                self.compiled = True
            except (RuntimeError, OSError):  # the compiler failed, or no cache to write to
                if jit:
                    raise
        elif mode == "background":
            self._background = BackgroundCompile(functions[:2], name)
        self._F, self._J, self._P = (_BufferedFunction(f) for f in functions)
        self._adopt_compiled()
        self._J_indptr = np.asarray(pattern.colind(), dtype=np.int32)
        self._J_indices = np.asarray(pattern.row(), dtype=np.int32)
        sP = P.sparsity()
        self._P_indptr = np.asarray(sP.colind(), dtype=np.int32)
        self._P_indices = np.asarray(sP.row(), dtype=np.int32)
        self._raw = None

    def _adopt_compiled(self) -> None:
        """Switch ``F`` and ``dF/dz`` to the background-compiled library once it is ready."""
        if self._background is None:
            return
        functions = self._background.poll()
        if functions is not None:
            self._F, self._J = _BufferedFunction(functions[0]), _BufferedFunction(functions[1])
            self.compiled, self._background = True, None
        elif self._background.failed:
            self._background = None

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
        self._F.theta[:] = th
        self._J.theta[:] = th
        return self._F, _BoundJacobian(self._J, self._J_indptr, self._J_indices)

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
        self._P.theta[:] = self._theta(theta)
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
