"""Games: generalized Nash equilibria with shared constraints, normalized or not.

``GNEP`` declares a game and solves it as one parametric MCP (factors and parameters are
runtime inputs); ``verify`` certifies a solution by best responses; ``trace`` follows a
branch of equilibria along factors; ``sensitivity`` and ``select`` differentiate and
optimize over the factors (the paper's bi-level selection).
"""
from .branches import jumps, trace
from .certificate import CertificateReport, verify
from .factors import alpha_factors, factor_matrix, normalize_first, normalize_sum
from .gnep import GNEP, Solution
from .mcp import ParametricMCP
from .selection import SelectionResult, select, sensitivity

__all__ = [
    "GNEP", "Solution", "CertificateReport", "SelectionResult", "ParametricMCP",
    "alpha_factors", "factor_matrix", "normalize_first", "normalize_sum",
    "jumps", "select", "sensitivity", "trace", "verify",
]
