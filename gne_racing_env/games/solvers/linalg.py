"""Newton systems of the MCP solvers: ``A = diag(r) J + diag(d) (+ eta I)``, sparse direct solves.

Both solvers need matrices of this one form (``r`` a row scaling, ``d`` a diagonal shift) on
the Jacobian's sparsity pattern plus the diagonal. When the Jacobian comes with the same CSC
index arrays every call (as :class:`~gne_racing_env.games.mcp.ParametricMCP` guarantees), the
pattern analysis is done once and each assembly is a few vectorized array operations. The
analysis is cached by the pattern's content across solves; it holds no numbers, so results
depend on the inputs only (not on which problems were solved before).

Factorizations (``linear_solver``):

- ``"qr"``: CasADi's sparse QR, symbolically analysed once per sparsity pattern (after a
  COLAMD fill-reducing permutation) and cached, called through fixed buffers. QR needs no
  pivoting, so it is stable on the indefinite, nonsymmetric matrices of games. Measured
  ~4x faster than SuperLU on a 310-variable game matrix (115 us vs 450 us).
- ``"dense"``: LAPACK LU with partial pivoting (``dgesv``) on a column-major buffer filled
  in place; for small or dense matrices, where sparse QR's fill makes it slow (a
  50-variable condensed game: dense Jacobian).
- ``"superlu"``: ``scipy.sparse.linalg.splu`` (ordering and factorization every call).
- ``"auto"`` (default): ``"dense"`` when ``n <= DENSE_MAX_N`` or the pattern is over
  ``DENSE_MIN_DENSITY`` full (and ``n <= 1000``), else ``"qr"``.

A singular or non-finite outcome is retried with ``A + eta I`` along
:data:`REGULARIZATION_LADDER`.
"""
from __future__ import annotations

import hashlib
import warnings
from collections import OrderedDict

import casadi as ca
import numpy as np
from scipy.linalg.lapack import dgesv as gesv
import scipy.sparse as sp
import scipy.sparse.linalg as spla

#: Relative regularizations tried in turn when a solve fails (times ``max(1, max|A|)``).
REGULARIZATION_LADDER = (1e-10, 1e-7, 1e-4, 1e-2)
LINEAR_SOLVERS = ("auto", "qr", "dense", "superlu")
DENSE_MAX_N = 100
DENSE_MIN_DENSITY = 0.2


class _CasadiQR:
    """A CasADi sparse-QR solve for one CSC pattern, with a COLAMD symmetric permutation."""

    def __init__(self, n: int, indptr: np.ndarray, indices: np.ndarray):
        ones = sp.csc_matrix((np.ones(indices.size), indices, indptr), shape=(n, n))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            perm = spla.splu(ones + sp.identity(n, format="csc") * n, permc_spec="COLAMD").perm_c
        # position of each original nonzero in the permuted pattern
        tagged = sp.csc_matrix((np.arange(1, indices.size + 1, dtype=float), indices, indptr), shape=(n, n))
        permuted = tagged[perm][:, perm].tocsc()
        permuted.sort_indices()
        self.nzmap = permuted.data.astype(np.int64) - 1
        self.perm = perm
        pattern = ca.Sparsity(n, n, permuted.indptr.tolist(), permuted.indices.tolist())
        A = ca.MX.sym("A", pattern)
        b = ca.MX.sym("b", n)
        x = ca.solve(A, b, "qr")
        # the residual's inf-norm flags numerically singular systems (QR does not fail loudly)
        self.expressions = ([A, b], [x, ca.norm_inf(ca.mtimes(A, x) - b)])
        self._fn = self.function("newton_solve")
        self._a = np.zeros(indices.size)
        self._b = np.zeros(n)
        self._x = np.zeros(n)
        self._r = np.zeros(1)
        self._buf, self._eval = self._fn.buffer()
        self._buf.set_arg(0, memoryview(self._a))
        self._buf.set_arg(1, memoryview(self._b))
        self._buf.set_res(0, memoryview(self._x))
        self._buf.set_res(1, memoryview(self._r))

    def function(self, name: str) -> ca.Function:
        """The solve as a CasADi function ``(nonzeros of the permuted A, permuted b) -> (x, ||A x - b||_inf)``."""
        return ca.Function(name, *self.expressions)

    def __call__(self, data: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, float]:
        """``(x, ||A x - b||_inf)`` for ``A`` given by its nonzeros ``data`` (original order);
        ``(nan, inf)`` when the factorization fails (a numerically singular ``A``: CasADi then
        leaves the outputs as they were, i.e. the previous system's solution and residual)."""
        self._a[:] = data[self.nzmap]
        self._b[:] = b[self.perm]
        self._eval()
        if self._buf.ret() != 0:
            return np.full(self._x.size, np.nan), float("inf")
        x = np.empty_like(self._x)
        x[self.perm] = self._x
        return x, float(self._r[0])


class _Pattern:
    """The analysis of one Jacobian pattern for one ``linear_solver`` (read-only, shared):
    ``A``'s pattern (``J``'s united with the diagonal), where ``J``'s nonzeros and the
    diagonal sit in it, the factorization kind and, for ``"qr"``, the symbolic QR."""

    def __init__(self, n: int, j_indptr: np.ndarray, j_indices: np.ndarray, linear_solver: str):
        cols = np.repeat(np.arange(n), np.diff(j_indptr))
        rows = j_indices
        present = np.zeros(n, dtype=bool)
        present[cols[rows == cols]] = True
        if present.all():
            self.merge = None
            indptr, indices = np.array(j_indptr), np.array(j_indices)  # copies: the cache outlives them
        else:  # unite J's pattern with the diagonal; merge maps J's nonzeros into it
            missing = np.flatnonzero(~present)
            all_rows = np.concatenate([rows, missing])
            all_cols = np.concatenate([cols, missing])
            order = np.lexsort((all_rows, all_cols))
            inv = np.empty_like(order)
            inv[order] = np.arange(order.size)
            self.merge = inv[: rows.size]
            indices = all_rows[order].astype(np.int32)
            indptr = np.concatenate([[0], np.cumsum(np.bincount(all_cols, minlength=n))]).astype(np.int32)
            cols = np.repeat(np.arange(n), np.diff(indptr))
        self.indptr, self.indices, self.cols = indptr, indices, cols
        diag_pos = np.flatnonzero(indices == cols)
        self.diag = diag_pos[np.argsort(indices[diag_pos])]
        kind = linear_solver
        if kind == "auto":
            dense = n <= DENSE_MAX_N or (indices.size >= DENSE_MIN_DENSITY * n * n and n <= 1000)
            kind = "dense" if dense else "qr"
        self.kind = kind
        # the QR's buffers are overwritten in full by every solve: sharing it carries no state
        self.qr = _CasadiQR(n, indptr, indices) if kind == "qr" else None
        self.dense_pos = cols.astype(np.intp) * n + indices if kind == "dense" else None


_PATTERNS: OrderedDict = OrderedDict()
_PATTERNS_SIZE = 32
#: Per ``(n, linear_solver)``: the index arrays last analysed and their pattern.
_LAST_ARRAYS: dict = {}


def _pattern_for(n: int, indptr: np.ndarray, indices: np.ndarray, linear_solver: str) -> _Pattern:
    """The cached :class:`_Pattern` of a CSC pattern (keyed by its content, least recently
    used dropped past :data:`_PATTERNS_SIZE`): the analysis, and the QR's, is done once.

    The same index arrays as last time (a :class:`~gne_racing_env.games.mcp.ParametricMCP`'s,
    passed to every new solve's system) skip hashing their content (~35 us a solve)."""
    last = _LAST_ARRAYS.get((n, linear_solver))
    if last is not None and last[0] is indptr and last[1] is indices:
        return last[2]
    key = (n, linear_solver, hashlib.blake2b(np.ascontiguousarray(indptr, dtype=np.int64).tobytes()
                                             + np.ascontiguousarray(indices, dtype=np.int64).tobytes(),
                                             digest_size=16).digest())
    pattern = _PATTERNS.get(key)
    if pattern is None:
        pattern = _PATTERNS[key] = _Pattern(n, indptr, indices, linear_solver)
        if len(_PATTERNS) > _PATTERNS_SIZE:
            _PATTERNS.popitem(last=False)
    else:
        _PATTERNS.move_to_end(key)
    _LAST_ARRAYS[(n, linear_solver)] = (indptr, indices, pattern)  # (holding the arrays: their ids stay theirs)
    return pattern


class NewtonSystem:
    """Assemble and solve ``(diag(r) J + diag(d) + eta I) x = b`` for an MCP of size ``n``."""

    def __init__(self, n: int, eta: float = 0.0, linear_solver: str = "auto"):
        if linear_solver not in LINEAR_SOLVERS:
            raise ValueError(f"unknown linear_solver {linear_solver!r}; choose one of {LINEAR_SOLVERS}")
        self.n = n
        self.eta = float(eta)  # always-on regularization
        self.linear_solver = linear_solver
        self._indptr = None
        self._indices = None  # J's pattern as last seen (identity checked on the fast path)
        self._p = None  # its _Pattern
        self._dense = None
        self.last_eta = 0.0

    @property
    def kind(self) -> str:
        """The factorization in use (``"qr"``, ``"dense"`` or ``"superlu"``; after the first assembly)."""
        return self._p.kind

    def _analyze(self, j_indptr: np.ndarray, j_indices: np.ndarray) -> None:
        self._p = _pattern_for(self.n, j_indptr, j_indices, self.linear_solver)
        self._indptr, self._indices = j_indptr, j_indices
        if self._p.kind == "dense":  # per system; entries off the pattern stay zero
            self._dense = np.zeros((self.n, self.n), order="F")
            self._dense_flat = self._dense.reshape(-1, order="F")  # a view
        else:
            self._dense = None

    def assemble(self, jac, z: np.ndarray, row_scale: np.ndarray | None = None,
                 diag: np.ndarray | None = None) -> np.ndarray:
        """Nonzeros of ``diag(row_scale) J(z) + diag(diag) + eta I`` on :meth:`matrix`'s pattern.

        ``jac(z)`` returns the Jacobian (sparse or dense); a ``jac`` with ``values(z)`` and
        fixed ``indptr``/``indices`` attributes (a CSC pattern) is called for the nonzeros only
        (``values`` must return a new array: it is scaled in place); one that also has
        ``scaled_values(z, r, d)`` (the nonzeros of ``diag(r) J(z) + diag(d)``, the same
        arithmetic) is asked for the whole matrix, when its pattern holds the diagonal.
        """
        values = getattr(jac, "values", None)
        if values is not None:
            if jac.indices is not self._indices:
                self._analyze(jac.indptr, jac.indices)
            scaled = getattr(jac, "scaled_values", None)
            if scaled is not None and self._p.merge is None:  # the whole matrix in one evaluation
                d = np.zeros(self.n) if diag is None else diag
                return scaled(z, np.ones(self.n) if row_scale is None else row_scale, d + self.eta if self.eta else d)
            jdata = values(z)
            data = jdata if self._p.merge is None else None
        else:
            J = jac(z)
            if not (sp.issparse(J) and J.format == "csc" and J.has_canonical_format):
                J = sp.csc_matrix(J, dtype=float)
                J.sum_duplicates()
            if J.shape != (self.n, self.n):
                raise ValueError(f"the Jacobian must be ({self.n}, {self.n}), got {J.shape}")
            if not (self._indices is not None and np.array_equal(J.indptr, self._indptr)
                    and np.array_equal(J.indices, self._indices)):
                self._analyze(J.indptr, J.indices)
            jdata = J.data
            data = np.array(jdata, dtype=float) if self._p.merge is None else None
        if data is None:
            data = np.zeros(self._p.indices.size)
            data[self._p.merge] = jdata
        if row_scale is not None:
            data *= row_scale[self._p.indices]
        if diag is not None:
            data[self._p.diag] += diag + self.eta if self.eta else diag
        elif self.eta:
            data[self._p.diag] += self.eta
        return data

    def scaled(self, data: np.ndarray, row_scale: np.ndarray, diag: np.ndarray) -> np.ndarray:
        """Nonzeros of ``diag(row_scale) A + diag(diag)`` for ``A``'s nonzeros ``data`` (a new array)."""
        out = data * row_scale[self._p.indices]
        out[self._p.diag] += diag
        return out

    def transpose_times(self, data: np.ndarray, v: np.ndarray) -> np.ndarray:
        """``A' v`` for ``A`` with nonzeros ``data`` (from :meth:`assemble`), without building ``A``."""
        return np.bincount(self._p.cols, data * v[self._p.indices], minlength=self.n)

    def matrix(self, data: np.ndarray) -> sp.csc_matrix:
        """The CSC matrix with nonzeros ``data`` (from :meth:`assemble`)."""
        return sp.csc_matrix((data, self._p.indices, self._p.indptr), shape=(self.n, self.n))

    def _factor_solve(self, data: np.ndarray, b: np.ndarray, accept: float) -> np.ndarray | None:
        """``A x = b`` by the chosen factorization; ``None`` if it fails or (QR, dense) the
        residual ``||A x - b||_inf`` exceeds ``accept`` (a numerically singular ``A``)."""
        if self._p.qr is not None:
            with np.errstate(all="ignore"):
                x, res = self._p.qr(data, b)
            if not res <= accept:
                return None
        elif self._dense is not None:
            A = self._dense
            self._dense_flat[self._p.dense_pos] = data
            _, _, x, info = gesv(A, b)  # copies A: A stays intact for the residual check
            if info != 0:  # info > 0: exactly singular
                return None
            with np.errstate(all="ignore"):
                res = A @ x
                res -= b
                res = np.abs(res, out=res).max() if b.size else 0.0
            if not res <= accept:
                return None
        else:
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # SuperLU warns on exactly singular matrices
                    x = spla.splu(self.matrix(data)).solve(b)
            except (RuntimeError, ValueError):
                return None
        return x if np.isfinite(x).all() else None

    def solve(self, data: np.ndarray, b: np.ndarray) -> np.ndarray | None:
        """Solve ``A x = b`` (``A``'s nonzeros from :meth:`assemble`); on a singular or
        non-finite outcome retry with ``A + eta I`` along :data:`REGULARIZATION_LADDER`.
        ``None`` if every attempt fails; ``last_eta`` records the extra regularization used."""
        accept = 1e-6 * (1.0 + (float(np.abs(b).max()) if b.size else 0.0))
        x = self._factor_solve(data, b, accept)
        self.last_eta = 0.0
        if x is not None:
            return x
        scale = max(1.0, float(np.max(np.abs(data), initial=0.0)))
        for rel in REGULARIZATION_LADDER:
            shifted = data.copy()
            shifted[self._p.diag] += rel * scale
            x = self._factor_solve(shifted, b, accept)
            if x is not None:
                self.last_eta = rel * scale
                return x
        return None
