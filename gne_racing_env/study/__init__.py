"""Experiments on top of the racing layer: single races, the paired Monte Carlo study, statistics."""
