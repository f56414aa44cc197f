"""gne-racing: non-normalized Generalized Nash Equilibria and game-theoretic racing.

Subpackages:
    games   -- racing-agnostic GNEP builder, parametric MCP, our own MCP solvers, certificates
    racing  -- tracks, the kinematic bicycle, the racing dynamic game
    envs    -- the PettingZoo racing env and the Gymnasium alpha-selection env
"""

__version__ = "0.1.0"
