"""Closed-loop GNE-MPC races keep the car bodies apart and on the track.

The two starts below are from the paper's sampler (seed 1): with the paper's 0.4 m collision
distance the first ended in box contact, and with no edge clearance the second left the track
(see ``agents.base.CLOSED_LOOP_D_SAFE`` / ``CLOSED_LOOP_LANE_MARGIN``).
"""
import math

import pytest

from agents import GNEMPCAgent
from gne_racing_env.study.montecarlo import StudyConfig, sample_starts
from agents import EGO, OPPONENT
from gne_racing_env.study.race import make_race_env, run_race

STARTS = sample_starts(StudyConfig(runs=4, seed=1))


@pytest.mark.parametrize("index, steps", [(0, 40), (3, 60)])
def test_normalized_race_has_no_contact_and_stays_on_track(index, steps):
    env = make_race_env("L", steps=steps)
    agents = {name: GNEMPCAgent(name, track=env.track, alpha=1.0, vehicle_params=env.params, time_limit=math.inf)
              for name in (EGO, OPPONENT)}
    result = run_race(env, agents, STARTS[index], steps=steps)
    assert result.steps == steps
    assert not result.crash and not result.offtrack and not result.opponent_offtrack
    assert result.failures == {EGO: 0, OPPONENT: 0}
    assert result.final_gap > result.initial_gap  # the faster ego closes in
