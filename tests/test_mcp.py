"""ParametricMCP: evaluation, derivatives, parameters without rebuilding, input checks."""
import casadi as ca
import numpy as np
import pytest
import scipy.sparse as sp

from gne_racing_env.games.jit import compiler_available
from gne_racing_env.games.mcp import ParametricMCP
from gne_racing_env.games.solvers.problems import path_lcp


def _facchinei_expressions():
    z = ca.SX.sym("z", 3)
    th = ca.SX.sym("th", 2)
    F = ca.vertcat(2 * (z[0] - 1) + th[0] * z[2], 2 * (z[1] - 0.5) + th[1] * z[2], 1 - z[0] - z[1])
    return F, z, th


def facchinei(name="facchinei", jit=None):
    """Paper, Example 1: min (x-1)^2, min (y-1/2)^2, shared x + y <= 1, factors theta = (a1, a2).
    z = [x, y, sigma]; closed form x = 1 - a/2, y = a/2, sigma = 1/(a1 + a2), a = a1/(a1+a2)."""
    return ParametricMCP(*_facchinei_expressions(), lb=[-np.inf, -np.inf, 0.0], ub=np.inf, name=name, jit=jit)


def test_residual_and_jacobians_match_closed_forms():
    mcp = facchinei()
    z, th = np.array([0.3, -0.2, 1.5]), np.array([2.0, 0.5])
    np.testing.assert_allclose(mcp.residual(z, th), [2 * (0.3 - 1) + 3.0, 2 * (-0.7) + 0.75, 0.9])
    np.testing.assert_allclose(mcp.jacobian(z, th).toarray(), [[2, 0, 2.0], [0, 2, 0.5], [-1, -1, 0]])
    np.testing.assert_allclose(mcp.parameter_jacobian(z, th).toarray(), [[1.5, 0], [0, 1.5], [0, 0]])
    assert mcp.n == 3 and mcp.n_theta == 2


def test_jacobian_pattern_is_fixed_and_contains_the_diagonal():
    mcp = facchinei()
    J1 = mcp.jacobian([0, 0, 0], [1, 1])
    J2 = mcp.jacobian([5, -3, 2], [0.1, 7])
    assert isinstance(J1, sp.csc_matrix)
    np.testing.assert_array_equal(J1.indptr, J2.indptr)
    np.testing.assert_array_equal(J1.indices, J2.indices)
    diag_present = [i in J1.indices[J1.indptr[i]:J1.indptr[i + 1]] for i in range(3)]
    assert all(diag_present)  # structural zero at (2, 2) kept


def test_jacobians_match_finite_differences_on_a_nonlinear_mcp():
    z = ca.SX.sym("z", 4)
    th = ca.SX.sym("th", 2)
    F = ca.vertcat(ca.sin(z[0]) * z[1] + th[0], z[1] ** 3 - th[1] * z[2], ca.exp(z[2]) - z[3], z[0] * z[3] * th[0])
    mcp = ParametricMCP(F, z, th)
    z0, t0, h = np.array([0.3, -1.2, 0.4, 2.0]), np.array([0.7, -1.1]), 1e-6
    Jfd = np.column_stack([(mcp.residual(z0 + h * e, t0) - mcp.residual(z0 - h * e, t0)) / (2 * h) for e in np.eye(4)])
    Pfd = np.column_stack([(mcp.residual(z0, t0 + h * e) - mcp.residual(z0, t0 - h * e)) / (2 * h) for e in np.eye(2)])
    np.testing.assert_allclose(mcp.jacobian(z0, t0).toarray(), Jfd, atol=1e-7)
    np.testing.assert_allclose(mcp.parameter_jacobian(z0, t0).toarray(), Pfd, atol=1e-7)


def test_natural_residual_closed_form():
    mcp = facchinei()
    z, th = np.array([0.5, 0.5, 0.0]), np.array([1.0, 1.0])
    # F = (-1, 0, 0): x free -> |F_x| = 1; sigma = 0 with F_sigma = 0 -> 0
    assert mcp.natural_residual(z, th) == pytest.approx(1.0)
    z_star = np.array([0.75, 0.25, 0.5])
    assert mcp.natural_residual(z_star, th) == pytest.approx(0.0, abs=1e-15)


@pytest.mark.parametrize("a1,a2", [(1, 1), (1, 3), (5, 0.2), (0.1, 0.1)])
def test_solutions_follow_the_factors_without_rebuilding(a1, a2):
    mcp = facchinei()
    functions = (mcp._F.fn, mcp._J.fn)
    res = mcp.solve([a1, a2])
    a = a1 / (a1 + a2)
    assert res.converged and res.status == "solved" and res.residual <= 1e-8
    np.testing.assert_allclose(res.z, [1 - a / 2, a / 2, 1 / (a1 + a2)], atol=1e-8)
    assert (mcp._F.fn, mcp._J.fn) == functions


def test_linear_reproduces_paths_lcp():
    M, q, z_star = path_lcp()
    res = ParametricMCP.linear(M, q, lb=0).solve(tol=1e-10)
    assert res.converged
    np.testing.assert_allclose(res.z, z_star, atol=1e-8)


def test_from_functions_with_dense_jacobian_and_two_sided_bounds():
    # F(z) = z^3 - c on [-1, 1]: z = clip(cbrt(c), -1, 1)
    c = np.array([8.0, -0.125, 0.5, -27.0])
    mcp = ParametricMCP.from_functions(lambda z: z ** 3 - c, lambda z: np.diag(3 * z ** 2), lb=-1.0, ub=1.0, n=4)
    res = mcp.solve(z0=np.full(4, 0.3))
    assert res.converged
    np.testing.assert_allclose(res.z, np.clip(np.cbrt(c), -1, 1), atol=1e-8)


def test_warm_start_from_the_solution_takes_at_most_one_iteration():
    mcp = facchinei()
    sol = mcp.solve([1.0, 2.0])
    again = mcp.solve([1.0, 2.0], sol.z, warm_start=True)
    assert again.converged and again.iterations <= 1


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (dict(theta=[1.0]), "theta must have 2"),
        (dict(theta=[1.0, np.nan]), "NaN or inf"),
        (dict(theta=None), "theta is required"),
        (dict(theta=[1, 1], z0=[0, 0]), "z0 must have 3"),
        (dict(theta=[1, 1], z0=[0, np.inf, 0]), "NaN or inf"),
        (dict(theta=[1, 1], method="simplex"), "unknown method"),
        (dict(theta=[1, 1], warm_start=True), "needs z0"),
        (dict(theta=[1, 1], tol=0.0), "tol must be > 0"),
        (dict(theta=[1, 1], time_limit=-1.0), "time_limit"),
    ],
)
def test_bad_solve_input_raises_value_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        facchinei().solve(**kwargs)


def test_bad_construction_raises_value_error():
    z = ca.SX.sym("z", 2)
    with pytest.raises(ValueError, match="lb > ub"):
        ParametricMCP(z, z, lb=[0, 2], ub=[1, 1])
    with pytest.raises(ValueError, match="as many entries as z"):
        ParametricMCP(ca.vertcat(z, z), z)
    with pytest.raises(ValueError, match="purely symbolic"):
        ParametricMCP(z, 2 * z)
    with pytest.raises(ValueError, match="lb must have 2"):
        ParametricMCP(z, z, lb=[0, 0, 0])
    with pytest.raises(ValueError, match="NaN"):
        ParametricMCP(z, z, ub=[np.nan, 1])
    with pytest.raises(ValueError, match="M must be"):
        ParametricMCP.linear(np.eye(3), np.ones(2))


@pytest.mark.skipif(not compiler_available(), reason="no C compiler")
def test_jit_compiled_functions_agree_and_are_cached(tmp_path, monkeypatch):
    from gne_racing_env.games import jit as jit_module

    monkeypatch.setattr(jit_module, "CACHE_DIR", tmp_path)
    plain = facchinei("fac_plain")
    compiled = facchinei("fac_jit", jit=True)
    assert compiled.compiled and len(list(tmp_path.glob("fac_jit_*.so"))) == 1
    z, th = np.array([0.1, 0.2, 0.3]), np.array([1.5, 0.5])
    np.testing.assert_allclose(compiled.residual(z, th), plain.residual(z, th), rtol=1e-14)
    np.testing.assert_allclose(compiled.jacobian(z, th).toarray(), plain.jacobian(z, th).toarray(), rtol=1e-14)
    facchinei("fac_jit", jit=True)
    assert len(list(tmp_path.glob("fac_jit_*.so"))) == 1  # reused, not recompiled



def test_default_jit_policy_compiles_mid_sized_sx_functions_now_and_large_ones_in_the_background(monkeypatch):
    """``jit=None``: SX functions within ``JIT_INSTRUCTIONS`` now, up to ``JIT_BACKGROUND_MAX``
    in the background (unless ``GNE_RACING_JIT=small``), MX and tiny ones never."""
    from gne_racing_env.games import jit as jit_module

    x = ca.SX.sym("x", 60)
    tiny = ca.Function("tiny", [x], [ca.sumsqr(x)])
    mid = ca.Function("mid", [x], [ca.vertcat(*[ca.sin(x[i] * x[j]) for i in range(60) for j in range(i, 60)])])
    lo, hi = jit_module.JIT_INSTRUCTIONS
    assert tiny.n_instructions() < lo <= mid.n_instructions() <= hi
    monkeypatch.setenv("GNE_RACING_JIT", "auto")
    expected = "now" if compiler_available() else None
    assert jit_module.jit_mode([tiny]) is None
    assert jit_module.jit_mode([mid]) == expected
    large = [mid] * (hi // mid.n_instructions() + 1)
    assert jit_module.jit_mode(large) == ("background" if compiler_available() else None)
    assert jit_module.jit_mode([mid] * (jit_module.JIT_BACKGROUND_MAX // mid.n_instructions() + 1)) is None
    X = ca.MX.sym("X", 60)
    assert jit_module.jit_mode([ca.Function("mx", [X], [ca.sin(X)])]) is None
    monkeypatch.setenv("GNE_RACING_JIT", "small")
    assert jit_module.jit_mode([mid]) == expected and jit_module.jit_mode(large) is None
    monkeypatch.setenv("GNE_RACING_JIT", "off")
    assert jit_module.jit_mode([mid]) is None
    monkeypatch.setenv("GNE_RACING_JIT", "fast")
    with pytest.raises(ValueError, match="GNE_RACING_JIT"):
        jit_module.jit_mode([mid])
    monkeypatch.setenv("GNE_RACING_JIT", "auto")
    assert not facchinei().compiled  # Example 1's few instructions stay in CasADi's virtual machine


@pytest.fixture
def background_only(tmp_path, monkeypatch):
    """A private cache where every SX problem is compiled in the background."""
    from gne_racing_env.games import jit as jit_module

    monkeypatch.setattr(jit_module, "CACHE_DIR", tmp_path)
    monkeypatch.setattr(jit_module, "JIT_INSTRUCTIONS", (0, 0))
    monkeypatch.setenv("GNE_RACING_JIT", "auto")
    return tmp_path


@pytest.mark.skipif(not compiler_available(), reason="no C compiler")
def test_background_compile_swaps_in_the_library_and_caches_it(background_only):
    plain = facchinei("fac_vm", jit=False)
    first = facchinei("fac_bg")
    assert first.wait_compiled(timeout=120) and first.compiled and not first.compiling
    assert sorted(p.suffix for p in background_only.glob("fac_bg_*")) == [".sha256", ".so"]  # no marker, log or source
    z, th = np.array([0.1, 0.2, 0.3]), np.array([1.5, 0.5])
    np.testing.assert_allclose(first.residual(z, th), plain.residual(z, th), rtol=1e-14)
    np.testing.assert_allclose(first.jacobian(z, th).toarray(), plain.jacobian(z, th).toarray(), rtol=1e-14)
    res = first.solve(th, np.zeros(3))
    assert res.converged and res.z == pytest.approx([1 - 0.375, 0.375, 0.5], abs=1e-8)  # a = 3/4
    assert facchinei("fac_bg").compiled  # the next instance loads the cached library at once


@pytest.mark.skipif(not compiler_available(), reason="no C compiler")
def test_background_compile_failure_keeps_the_virtual_machine(background_only, monkeypatch):
    monkeypatch.setenv("CC", "false")  # a "compiler" that always fails
    mcp = facchinei("fac_broken")
    assert not mcp.wait_compiled(timeout=60, poll=0.05) and not mcp.compiled and not mcp.compiling
    assert list(background_only.glob("fac_broken_*.failed")) and not list(background_only.glob("*.so"))
    assert mcp.solve(np.array([1.0, 1.0]), np.zeros(3)).converged  # still solves, in CasADi's VM
    assert not facchinei("fac_broken").wait_compiled(timeout=1)  # no second attempt


@pytest.mark.skipif(not compiler_available(), reason="no C compiler")
def test_a_compile_running_elsewhere_is_waited_for_not_repeated(background_only):
    from gne_racing_env.games import jit as jit_module

    F, z, th = _facchinei_expressions()
    functions = [ca.Function("fac_other_F", [z, th], [F]), ca.Function("fac_other_J", [z, th], [ca.jacobian(F, z)])]
    flags = jit_module.BACKGROUND_FLAGS
    lib = jit_module.library_path(functions, "fac_other", flags)
    lib.parent.mkdir(parents=True, exist_ok=True)
    lib.with_suffix(".building").touch()  # another process is compiling it
    job = jit_module.BackgroundCompile(functions, "fac_other")
    assert job.poll() is None and not job.failed
    assert not list(background_only.glob("*.c"))  # no source written, no compiler started
    jit_module.compile_functions(functions, "fac_other", flags)  # "the other process" finishes
    assert job.poll() is not None

def test_an_unwritable_cache_keeps_the_virtual_machine(tmp_path, monkeypatch):
    from gne_racing_env.games import jit as jit_module

    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    monkeypatch.setattr(jit_module, "CACHE_DIR", blocker / "cache")
    monkeypatch.setattr(jit_module, "JIT_INSTRUCTIONS", (0, 0))
    monkeypatch.setenv("GNE_RACING_JIT", "auto")
    mcp = facchinei("fac_nowhere")
    assert not mcp.wait_compiled(timeout=1) and not mcp.compiled
    assert mcp.solve(np.array([1.0, 1.0]), np.zeros(3)).converged


def _fac_functions(name):
    F, z, th = _facchinei_expressions()
    return [ca.Function(f"{name}_F", [z, th], [F]), ca.Function(f"{name}_J", [z, th], [ca.jacobian(F, z)])]


def test_default_cache_is_per_user_and_private(tmp_path, monkeypatch):
    from gne_racing_env.games import jit as jit_module

    monkeypatch.delenv("GNE_RACING_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert jit_module.default_cache_dir() == tmp_path / "xdg" / "gne-racing"
    monkeypatch.setenv("XDG_CACHE_HOME", "relative/ignored")  # the XDG spec: only absolute paths count
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert jit_module.default_cache_dir() == tmp_path / "home" / ".cache" / "gne-racing"
    monkeypatch.setenv("GNE_RACING_CACHE", str(tmp_path / "mine"))
    assert jit_module.default_cache_dir() == tmp_path / "mine"
    assert jit_module.cache_problem(tmp_path / "fresh" / "cache") is None
    assert (tmp_path / "fresh" / "cache").stat().st_mode & 0o777 == 0o700


@pytest.mark.skipif(not compiler_available(), reason="no C compiler")
@pytest.mark.parametrize("how", ["world-writable", "foreign-owned"])
def test_an_unsafe_cache_is_refused_with_one_line_and_never_written(tmp_path, monkeypatch, capfd, how):
    import os

    from gne_racing_env.games import jit as jit_module

    shared = tmp_path / "shared"
    shared.mkdir()
    if how == "world-writable":
        shared.chmod(0o777)
        expected = "others may write to it (mode 777)"
    else:
        uid = os.getuid()
        monkeypatch.setattr(os, "getuid", lambda: uid + 1)
        expected = f"it is owned by uid {uid}, not by you (uid {uid + 1})"
    monkeypatch.setattr(jit_module, "CACHE_DIR", shared)
    monkeypatch.setattr(jit_module, "_REFUSED", set())
    monkeypatch.setattr(jit_module, "JIT_INSTRUCTIONS", (0, 0))
    monkeypatch.setenv("GNE_RACING_JIT", "auto")
    background = facchinei("fac_shared")  # would compile in the background: the virtual machine instead
    assert not background.compiled and not background.compiling
    now = facchinei("fac_shared_now", jit=True)  # compiled in a private temporary directory
    assert now.compiled and now.solve(np.array([1.5, 0.5]), np.zeros(3)).converged
    assert list(shared.iterdir()) == []
    err = capfd.readouterr().err
    assert err == (f"gne-racing: warning: not using the compile cache {shared}: {expected}; compiling privately or "
                   "using CasADi's virtual machine (set GNE_RACING_CACHE to a directory only you can write)\n")


def _replace(path, data: bytes) -> None:
    """Put ``data`` at ``path`` as a new file (as a copy would): rewriting a library this
    process has loaded in place would break the loaded mapping itself."""
    tmp = path.with_suffix(".new")
    tmp.write_bytes(data)
    tmp.replace(path)


_CUT_SCRIPT = """
import sys
import numpy as np
from gne_racing_env.games import jit
import casadi as ca
sys.path.insert(0, "tests")
from test_mcp import _fac_functions
functions = _fac_functions("fac_cut")
compiled = jit.compile_functions(functions, "fac_cut")
print(float(compiled[0](np.array([0.1, 0.2, 0.3]), np.array([1.5, 0.5]))[0]))
"""


@pytest.mark.skipif(not compiler_available(), reason="no C compiler")
def test_a_truncated_cached_library_is_rebuilt_not_loaded(tmp_path):
    """The crash once seen: a library cut to its first 1,000 bytes in the cache, a new process
    loads it (``ca.external`` mapped it and died of SIGBUS, exit 135)."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    from gne_racing_env.games import jit as jit_module

    env = {**os.environ, "GNE_RACING_CACHE": str(tmp_path), "PYTHONPATH": str(Path(__file__).parents[1])}
    run = lambda: subprocess.run([sys.executable, "-c", _CUT_SCRIPT], capture_output=True, text=True, env=env,
                                 cwd=Path(__file__).parents[1], timeout=120)
    first = run()
    assert first.returncode == 0 and first.stderr == "", first.stderr
    (lib,) = tmp_path.glob("fac_cut_*.so")
    whole = lib.read_bytes()
    assert jit_module.digest_path(lib).read_text() == jit_module.file_digest(lib)
    lib.write_bytes(whole[:1000])
    second = run()
    assert second.returncode == 0 and second.stdout == first.stdout  # the same F(z), from a rebuilt library
    assert second.stderr == (f"gne-racing: warning: cached library {lib} deleted, to be rebuilt: it does not match "
                             "the digest recorded when it was built\n")
    assert abs(len(lib.read_bytes()) - len(whole)) < 64  # whole again (gcc embeds the temporary source name)
    assert jit_module.digest_path(lib).read_text() == jit_module.file_digest(lib)


@pytest.mark.skipif(not compiler_available(), reason="no C compiler")
def test_a_library_that_does_not_load_is_deleted(tmp_path, monkeypatch, capfd):
    from gne_racing_env.games import jit as jit_module

    monkeypatch.setattr(jit_module, "CACHE_DIR", tmp_path)
    functions = _fac_functions("fac_junk")
    lib = jit_module.library_path(functions, "fac_junk")
    _replace(lib, b"\x7fELF not really")  # its digest matches, but it is no shared object
    jit_module.digest_path(lib).write_text(jit_module.file_digest(lib))
    assert jit_module.load_library(lib, [f.name() for f in functions]) is None
    assert not lib.exists() and not jit_module.digest_path(lib).exists()
    assert capfd.readouterr().err.startswith(f"gne-racing: warning: cached library {lib} deleted, to be rebuilt: "
                                             "it does not load (")
    _replace(lib, b"no digest recorded")
    jit_module.digest_path(lib).unlink(missing_ok=True)
    compiled = jit_module.compile_functions(functions, "fac_junk")  # rebuilt, then loaded
    assert jit_module.digest_path(lib).read_text() == jit_module.file_digest(lib)
    z, th = np.array([0.1, 0.2, 0.3]), np.array([1.5, 0.5])
    np.testing.assert_allclose(np.asarray(compiled[0](z, th)).ravel(), np.asarray(functions[0](z, th)).ravel())


@pytest.mark.skipif(not compiler_available(), reason="no C compiler")
def test_background_compile_replaces_a_damaged_library(background_only, capfd):
    from gne_racing_env.games import jit as jit_module

    first = facchinei("fac_bg_cut")
    assert first.wait_compiled(timeout=120)
    (lib,) = background_only.glob("fac_bg_cut_*.so")
    assert jit_module.digest_path(lib).read_text() == jit_module.file_digest(lib)  # recorded by the detached job
    _replace(lib, lib.read_bytes()[:1000])
    second = facchinei("fac_bg_cut")  # not loaded: deleted, compiled again in the background
    assert not second.compiled and second.wait_compiled(timeout=120)
    assert "deleted, to be rebuilt" in capfd.readouterr().err


@pytest.mark.parametrize("jit", [False, pytest.param(True, marks=pytest.mark.skipif(not compiler_available(),
                                                                                     reason="no C compiler"))])
def test_one_evaluation_gives_what_the_solvers_computed_in_numpy(jit):
    """The residual's Fischer-Burmeister values and the Jacobian's scaled form, evaluated with
    F (the semismooth Newton's fast path), equal the numpy arithmetic they replace, bit for bit,
    on every kind of bound (free, lower, upper, both) and at the kink phi(0, 0)."""
    from gne_racing_env.games.solvers.semismooth_newton import FischerBurmeister

    z = ca.SX.sym("z", 4)
    th = ca.SX.sym("th", 1)
    F = ca.vertcat(z[0] ** 2 - th[0] * z[1], ca.sin(z[1]) + z[2] * z[3], z[0] * z[2] - 1.0, ca.exp(z[3]) - z[1])
    lb, ub = np.array([-np.inf, 0.0, -np.inf, -1.0]), np.array([np.inf, np.inf, 2.0, 1.0])
    mcp = ParametricMCP(F, z, th, lb=lb, ub=ub, name=f"fused_{int(jit)}", jit=jit)
    fb = FischerBurmeister(lb, ub)
    fun, jac = mcp._bind([0.7])
    rng = np.random.default_rng(0)
    points = [rng.normal(size=4) for _ in range(50)] + [np.array([1.0, 0.0, 1.0, 0.0])]  # z1 = 0 = F1: the kink
    for point in points:
        F_z, Phi, da, db = fun.fischer_burmeister(point)
        np.testing.assert_array_equal(F_z, fun(point))
        for fused, numpy_value in zip((Phi, da, db), fb(point, F_z)):
            np.testing.assert_array_equal(fused, numpy_value)
        r, d = rng.normal(size=4), rng.normal(size=4)
        J = mcp.jacobian(point, [0.7])
        expected = J.data * r[J.indices]
        expected[J.indices == np.repeat(np.arange(4), np.diff(J.indptr))] += d
        np.testing.assert_array_equal(jac.scaled_values(point, r, d), expected)
        np.testing.assert_array_equal(jac.values(point), J.data)  # unscaled again after a scaled call


def _hs071():
    """Hock-Schittkowski 71 (IPOPT's own example): its optimum is known to 8 digits."""
    x = ca.SX.sym("x", 4)
    f = x[0] * x[3] * (x[0] + x[1] + x[2]) + x[2]
    g = ca.vertcat(x[0] * x[1] * x[2] * x[3], ca.sumsqr(x))
    return {"x": x, "f": f, "g": g}, dict(x0=[1, 5, 5, 1], lbx=1, ubx=5, lbg=[25, 40], ubg=[ca.inf, 40])


@pytest.mark.skipif(not compiler_available(), reason="no C compiler")
def test_an_nlp_solver_runs_in_the_virtual_machine_until_its_library_is_ready(background_only):
    from gne_racing_env.games.ipopt import ipopt_solver

    nlp, bounds = _hs071()
    plain = ipopt_solver("hs071_vm", nlp, tol=1e-10)(**bounds)
    solver = ipopt_solver("hs071", nlp, compiled=True, tol=1e-10)
    first = solver(**bounds)  # the background compile has just started: CasADi's virtual machine
    assert solver.stats()["success"]
    assert solver.wait_compiled(timeout=120) and solver.compiled and not solver.compiling
    assert sorted(p.suffix for p in background_only.glob("hs071_*")) == [".sha256", ".so"]
    again = solver(**bounds)  # now the library
    assert solver.stats()["success"] and solver.stats()["iter_count"] > 0
    for r in (first, again):
        np.testing.assert_allclose(np.asarray(r["x"]).ravel(), [1.0, 4.74299963, 3.82114998, 1.37940829], atol=1e-7)
        assert float(r["f"]) == pytest.approx(17.0140173, abs=1e-6)
        np.testing.assert_allclose(np.asarray(r["x"]), np.asarray(plain["x"]), atol=1e-12)
    assert ipopt_solver("hs071", nlp, compiled=True, tol=1e-10).compiled  # the next one loads the cache at once


@pytest.mark.skipif(not compiler_available(), reason="no C compiler")
def test_an_nlp_solver_whose_compile_fails_keeps_the_virtual_machine(background_only, monkeypatch):
    from gne_racing_env.games.ipopt import ipopt_solver

    monkeypatch.setenv("CC", "false")
    nlp, bounds = _hs071()
    solver = ipopt_solver("hs071_broken", nlp, compiled=True, tol=1e-10)
    assert not solver.wait_compiled(timeout=60, poll=0.05) and not solver.compiled and not solver.compiling
    assert float(solver(**bounds)["f"]) == pytest.approx(17.0140173, abs=1e-6) and solver.stats()["success"]
