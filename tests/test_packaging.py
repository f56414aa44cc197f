"""The wheel a user installs: built from the checkout, installed into a fresh venv, run elsewhere.

The venv sees the dependencies of the development venv through a ``.pth`` line (no downloads)
but not the checkout: the package, its console script and the shipped alpha policy must all
come from the wheel.
"""
import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
#: The installed venv's environment: no PYTHONPATH, which would put a checkout before the wheel.
CLEAN_ENV = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("wheel")
    source = tmp / "source"  # a copy, so that the build leaves nothing in the checkout
    shutil.copytree(ROOT, source, ignore=shutil.ignore_patterns(".venv", ".git", "build", "*.egg-info", "__pycache__",
                                                                "out", "runs", "docs"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "--no-build-isolation",
                    "-w", str(tmp), str(source)], check=True, capture_output=True)
    wheel = next(tmp.glob("gne_racing-*.whl"))
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True)
    python = venv / "bin" / "python"
    site = Path(subprocess.run([str(python), "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"],
                               check=True, capture_output=True, text=True).stdout.strip())
    (site / "development_dependencies.pth").write_text(sysconfig.get_path("purelib") + "\n")
    subprocess.run([sys.executable, "-m", "pip", "--python", str(python), "install", "--quiet", "--no-deps",
                    str(wheel)], check=True, capture_output=True)
    elsewhere = tmp / "elsewhere"
    elsewhere.mkdir()
    return wheel, venv, elsewhere


def test_wheel_ships_the_policy_and_no_train_package(installed):
    wheel, _, _ = installed
    names = zipfile.ZipFile(wheel).namelist()
    for model in ("alpha_ppo", "driver_ppo"):
        assert f"agents/models/{model}.zip" in names and f"agents/models/{model}.json" in names
    assert not [n for n in names if n.startswith("train/")]
    assert "gne_racing_env/games/solvers/newton_loop.c" in names  # the compiled Newton loop's C
    metadata = next(n for n in names if n.endswith("METADATA"))
    assert "License-Expression: MIT" in zipfile.ZipFile(wheel).read(metadata).decode()


def test_installed_package_runs_a_meta_race_outside_the_checkout(installed):
    _, venv, elsewhere = installed
    code = ("import agents, gne_racing_env, importlib.util; from agents import MetaAlphaAgent; "
            "a = MetaAlphaAgent(); print(agents.__file__); print(gne_racing_env.__file__); "
            "print(importlib.util.find_spec('train')); print(a.k)")
    run = subprocess.run([str(venv / "bin" / "python"), "-c", code], cwd=elsewhere, capture_output=True, text=True,
                         env=CLEAN_ENV)
    assert run.returncode == 0, run.stderr
    agents_file, package_file, train_spec, k = run.stdout.split()
    assert agents_file.startswith(str(venv)) and package_file.startswith(str(venv))
    assert train_spec == "None" and k == "5"
    race = subprocess.run([str(venv / "bin" / "gne-race"), "race", "--ego-agent", "meta", "--no-gif", "--steps", "3"],
                          cwd=elsewhere, capture_output=True, text=True, env=CLEAN_ENV)
    assert race.returncode == 0, race.stderr
    assert "ego meta" in race.stdout and "3 steps" in race.stdout
