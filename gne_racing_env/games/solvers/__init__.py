"""Our own solvers for box-constrained mixed complementarity problems (MCPs).

- :func:`interior_point` -- primal-dual interior point (robust from cold starts);
- :func:`semismooth_newton` -- Fischer–Burmeister semismooth Newton (fast near a solution);
- :func:`josephy_newton` -- Josephy-Newton with Lemke pivoting (exact linearized MCPs, PATH's idea);
- :func:`solve_mcp` -- input checks, shared limits and ``method="auto"`` combining them.

All return an :class:`MCPResult`.
"""
from .auto import METHODS, solve_mcp
from .base import MCPResult, natural_residual
from .interior_point import interior_point
from .josephy_newton import josephy_newton
from .semismooth_newton import semismooth_newton

__all__ = ["MCPResult", "METHODS", "interior_point", "josephy_newton", "natural_residual", "semismooth_newton",
           "solve_mcp"]
