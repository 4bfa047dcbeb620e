"""One import namespace: the project installs under `dhn` only, so it can sit beside ROS 2's `launch`
or an `agents` SDK without either silently replacing the other."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

FOREIGN = ("common", "launch", "agents", "aggregator", "plant_sim", "dhn_gym")


def _py(code: str, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=cwd, env=env, timeout=120)


def test_the_package_imports_as_dhn_only(tmp_path):
    r = _py("import dhn.agents.node, dhn.plant_sim.plant, dhn.aggregator.fqi, dhn.launch.cli, dhn.bus.messages, "
            "dhn.gym; print(dhn.agents.__name__)", tmp_path)
    assert r.returncode == 0 and r.stdout.strip() == "dhn.agents", r.stderr
    for name in FOREIGN:
        r = _py(f"import {name}", tmp_path)
        assert r.returncode != 0 and "ModuleNotFoundError" in r.stderr, (name, r.stdout, r.stderr)


@pytest.mark.parametrize("entry", ["module", "script"])
def test_dhn_works_with_stand_in_launch_and_agents_packages_first_on_the_path(tmp_path, entry):
    for name in ("launch", "agents", "common"):
        pkg = tmp_path / "shadow" / name
        pkg.mkdir(parents=True)
        (pkg / "__init__.py").write_text(f"raise ImportError('the stand-in {name} package was imported')\n")
    env = {**os.environ, "PYTHONPATH": str(tmp_path / "shadow")}
    cmd = [sys.executable, "-m", "dhn", "--help"] if entry == "module" else [str(Path(sys.executable).parent / "dhn"),
                                                                               "--help"]
    if entry == "script" and not Path(cmd[0]).exists():
        pytest.skip("the dhn console script is not installed beside this interpreter")
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=tmp_path / "shadow", env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "simulate" in r.stdout and "stand-in" not in r.stderr
    # and the stand-in is what `import launch` gives there: the project did not take the name
    r = _py("import launch", tmp_path / "shadow", env)
    assert "the stand-in launch package was imported" in r.stderr
