"""Racing layer, the world model: tracks, the kinematic bicycle, car-body contact, start-state
samplers and the racing dynamic game (:mod:`.game`, a GNEP)."""
from .scenarios import (PAPER_MC_V_MAX, corner_turns, grid_start, sample_corner, sample_paper_mc, sample_reliability_start,
                        start_is_clear)
from .track import TRACK_NAMES, Track, make_track
from .vehicle import INPUT_NAMES, STATE_NAMES, Vehicle, VehicleParams, vehicle_derivative

__all__ = ["TRACK_NAMES", "Track", "make_track", "INPUT_NAMES", "STATE_NAMES", "Vehicle", "VehicleParams",
           "vehicle_derivative", "PAPER_MC_V_MAX", "corner_turns", "grid_start", "sample_corner", "sample_paper_mc",
           "sample_reliability_start", "start_is_clear"]
