"""Experiments built from agents in envs: single races, one study runner (local processes or Ray),
the paired Monte Carlo study, the alpha-policy evaluation, the alpha sweeps, the AlphaSelect
task env, statistics and figures."""
