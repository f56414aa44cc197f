"""Test-suite settings.

``GNE_RACING_JIT=small``: problems too large to compile in a few seconds (the racing game)
run in CasADi's virtual machine, so a run neither starts ~40 s background compiles nor
depends on what an earlier run left in the cache. ``tests/test_mcp.py`` covers the
background path on its own, in a private cache.
"""
import os

os.environ.setdefault("GNE_RACING_JIT", "small")
