"""A car's observation in the racing env, from every car's state: the one definition the env
(:mod:`gne_racing_env.envs.racing_env`, whose docstring gives the layout) and the agents that
drive from observations share."""
from __future__ import annotations

import numpy as np

from .track import Track


def observe(track: Track, xs: list, i: int, others, lookahead) -> np.ndarray:
    """Car ``i``'s observation (float32, layout in the module docstring).

    ``xs``: every car's 6-state ``[v, e_psi, s, e_y, X, Y]`` as nested lists (``s``
    unwrapped); ``others``: the indices of the other cars in observation order;
    ``lookahead``: the curvature look-ahead distances (m). The env and
    agents that drive from it (:class:`agents.RLDriverAgent`, which rebuilds it from the states) share it.
    """
    L, closed, pi = track.length, track.closed, np.pi
    kappa_at = track.kappa_theta_scalar
    v, e_psi, s, e_y = xs[i][0], xs[i][1], xs[i][2], xs[i][3]
    row = [v, (e_psi + pi) % (2 * pi) - pi, e_y, s % L if closed else s]
    for j in others:
        other = xs[j]
        row += [track.signed_gap(other[2], s), other[3] - e_y, other[0] - v,
                (other[1] - e_psi + pi) % (2 * pi) - pi]
    row += [kappa_at(s + d)[0] for d in lookahead]
    return np.array(row, dtype=np.float32)
