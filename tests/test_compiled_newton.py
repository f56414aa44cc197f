"""The semismooth Newton loop in C (``solvers/compiled_newton.py``) against the Python loop."""
import casadi as ca
import numpy as np
import pytest

from gne_racing_env.games.mcp import ParametricMCP
from gne_racing_env.games.jit import compiler_available
from gne_racing_env.games.solvers import compiled_newton

pytestmark = pytest.mark.skipif(not compiler_available(), reason="needs a C compiler")

N = 150  # above linalg.DENSE_MAX_N, sparse: the Newton matrix is factorized by QR


def _nonlinear_mcp() -> ParametricMCP:
    """A sparse nonlinear MCP of 150 variables: a chain of coupled cubic stationarity rows;
    the first third free, the second ``>= 0``, the last in ``[0, 1]``; ``theta`` shifts every row."""
    z, theta = ca.SX.sym("z", N), ca.SX.sym("theta", N)
    F = [3.0 * z[i] + 0.2 * z[i] ** 3 - (z[i - 1] if i else 0) - (z[i + 1] if i < N - 1 else 0) + theta[i]
         for i in range(N)]
    F[0] = F[0] + ca.log(z[0] + 10.0)  # not finite for z[0] <= -10
    lb = np.r_[np.full(N // 3, -np.inf), np.zeros(N - N // 3)]
    ub = np.r_[np.full(2 * N // 3, np.inf), np.ones(N - 2 * N // 3)]
    return ParametricMCP(ca.vertcat(*F), z, theta, lb, ub, name="chain_mcp", jit=True)


@pytest.fixture(scope="module")
def mcp():
    m = _nonlinear_mcp()
    m.wait_compiled()
    return m


def _theta():
    return np.sin(np.arange(N)) * 2.0


def _both(mcp, monkeypatch, **options):
    """The same solve through the compiled loop and through the Python loop."""
    compiled = mcp.solve(_theta(), **options)
    monkeypatch.setenv("GNE_RACING_NEWTON_LOOP", "off")
    python = mcp.solve(_theta(), **options)
    monkeypatch.delenv("GNE_RACING_NEWTON_LOOP")
    return compiled, python


def test_the_compiled_loop_is_built_for_a_compiled_qr_mcp(mcp):
    assert mcp.compiled and mcp._compiled_newton() is not None


def test_the_compiled_loop_solves_as_the_python_loop(mcp, monkeypatch):
    compiled, python = _both(mcp, monkeypatch, z0=np.full(N, 0.5), method="semismooth_newton", tol=1e-10)
    assert compiled.status == python.status == "solved"
    assert compiled.iterations == python.iterations >= 3
    np.testing.assert_allclose(compiled.z, python.z, rtol=0, atol=1e-12)
    assert mcp.natural_residual(compiled.z, _theta()) <= 1e-10
    assert np.all(compiled.z >= mcp.lb) and np.all(compiled.z <= mcp.ub)


@pytest.mark.parametrize("options, status", [({"max_iter": 2}, "max_iterations"),
                                             ({"stage_iter": 1}, "stalled"),
                                             ({"time_limit": 1e-9}, "time_limit")])
def test_the_compiled_loop_stops_as_the_python_loop(mcp, monkeypatch, options, status):
    compiled, python = _both(mcp, monkeypatch, z0=np.full(N, 0.5), method="semismooth_newton", tol=1e-10, **options)
    assert compiled.status == python.status == status
    assert compiled.iterations == python.iterations
    np.testing.assert_allclose(compiled.z, python.z, rtol=0, atol=1e-12)


def test_a_nonfinite_start_is_a_status(mcp, monkeypatch):
    z0 = np.full(N, 0.5)
    z0[0] = -20.0  # log(z[0] + 10) is NaN
    compiled, python = _both(mcp, monkeypatch, z0=z0, method="semismooth_newton")
    assert compiled.status == python.status == "nonfinite" and not compiled.converged


def test_a_singular_newton_matrix_hands_back_to_the_python_loop(monkeypatch):
    """Row 0 is ``z_0^2 + theta_0``: its Jacobian row vanishes at ``z_0 = 0``, the QR fails there, the
    Python loop's regularization ladder takes the step, and the solve goes on to the same answer."""
    z, theta = ca.SX.sym("z", N), ca.SX.sym("theta", N)
    F = ca.vertcat(z[0] ** 2 + 0.5 * z[0] ** 3 - theta[0], *[2.0 * z[i] - 0.5 * z[i - 1] + theta[i] for i in range(1, N)])
    mcp = ParametricMCP(F, z, theta, lb=np.r_[-np.inf, np.zeros(N - 1)], name="singular_mcp", jit=True)
    mcp.wait_compiled()
    assert mcp._compiled_newton() is not None
    th = np.r_[1.0, -np.ones(N - 1)]
    ran = []
    original = compiled_newton.CompiledNewton.run

    def run(self, *args, **kwargs):
        out = original(self, *args, **kwargs)
        ran.append(out[1])
        return out

    monkeypatch.setattr(compiled_newton.CompiledNewton, "run", run)
    res = mcp.solve(th, z0=np.zeros(N), method="semismooth_newton", tol=1e-10)
    assert ran == [len(compiled_newton.STATUSES) - 1]  # handed back
    monkeypatch.setenv("GNE_RACING_NEWTON_LOOP", "off")
    python = mcp.solve(th, z0=np.zeros(N), method="semismooth_newton", tol=1e-10)
    assert res.status == python.status == "solved"
    np.testing.assert_allclose(res.z, python.z, rtol=0, atol=1e-10)
    assert res.z[0] > 0 and abs(res.z[0] ** 2 + 0.5 * res.z[0] ** 3 - 1.0) <= 1e-10


def test_the_portfolio_charges_the_compiled_iterations_to_its_shared_limit(mcp):
    res = mcp.solve(_theta(), z0=np.full(N, 0.5), method="auto", warm_start=True, tol=1e-10)
    assert res.converged and res.stages[0].method == "semismooth_newton"
    assert res.iterations == sum(stage.iterations for stage in res.stages) >= 3


@pytest.mark.parametrize("options", [{"z0": np.zeros(N)}, {"z0": np.full(N, 0.5), "warm_start": True},
                                     {"z0": np.zeros(N), "max_iter": 5}])
def test_the_compiled_interior_point_runs_as_the_python_one(mcp, monkeypatch, options):
    compiled, python = _both(mcp, monkeypatch, method="interior_point", tol=1e-9, **options)
    assert compiled.status == python.status
    assert compiled.iterations == python.iterations
    np.testing.assert_allclose(compiled.z, python.z, rtol=0, atol=1e-12)
    if "max_iter" in options:
        assert compiled.status == "max_iterations" and compiled.iterations == 5
    else:
        assert compiled.status == "solved" and mcp.natural_residual(compiled.z, _theta()) <= 1e-9


def test_the_cold_portfolio_runs_as_the_python_one(mcp, monkeypatch):
    compiled, python = _both(mcp, monkeypatch, z0=np.zeros(N), method="auto", tol=1e-10)
    assert compiled.status == python.status == "solved"
    assert [(s.method, s.status, s.iterations) for s in compiled.stages] == \
        [(s.method, s.status, s.iterations) for s in python.stages]
    np.testing.assert_allclose(compiled.z, python.z, rtol=0, atol=1e-12)
