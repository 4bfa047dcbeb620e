"""The README's commands run as written (with small sizes): the set-up's main job and the quick tour."""
from __future__ import annotations

import json
import re
import shlex
import subprocess
import sys
import time
import tomllib
import urllib.request
from pathlib import Path

import pytest

from dhn.bus.session import free_tcp_port

REPO = Path(__file__).resolve().parents[1]
README = (REPO / "README.md").read_text()
SMALL = {"--days": "1", "--buildings": "6"}


def _block(heading: str) -> list[str]:
    """The commands of the first code block under `heading` (comments stripped)."""
    part = README.split(heading, 1)[1]
    block = part.split("```", 2)[1]
    return [line.split("  #", 1)[0].strip() for line in block.strip().splitlines() if line.strip()]


def _small(cmd: str, tmp: Path) -> list[str]:
    """The command with small sizes and its run folders under tmp."""
    argv = shlex.split(cmd)
    assert argv[0] == "dhn", cmd
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if a in SMALL and i + 1 < len(argv):
            out += [a, SMALL[a]]
            i += 2
            continue
        out.append(str(tmp / a) if a.startswith("runs/") else a)
        i += 1
    if out[1] in ("simulate", "swarm") and "--buildings" not in out:
        out += ["--buildings", SMALL["--buildings"]]
    return [sys.executable, "-m", "dhn", *out[1:]]


def _run(argv: list[str], timeout: float = 900) -> subprocess.CompletedProcess:
    r = subprocess.run(argv, capture_output=True, text=True, cwd=REPO, timeout=timeout)
    assert r.returncode == 0, (argv, r.stderr[-3000:])
    return r


def test_readme_is_a_users_page():
    assert len(README.splitlines()) <= 160
    for heading in ("## Set up", "## Quick tour", "## Command line", "## Architecture", "## Results"):
        assert heading in README
    assert "pytest -q" in README
    for img in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", README):
        assert (REPO / img).is_file(), img


@pytest.mark.slow
def test_setup_and_quick_tour_commands_run_as_written(tmp_path):
    setup = [c for c in _block("## Set up") if c.startswith("dhn ")]
    assert setup == ["dhn simulate --controller default --days 7 --out runs/default"]
    tour = _block("## Quick tour")
    assert [shlex.split(c)[1] for c in tour] == ["simulate", "report", "swarm", "monitor", "sweep"]
    _run(_small(setup[0], tmp_path))
    assert (tmp_path / "runs/default/summary.json").is_file()
    for cmd in tour:
        argv = _small(cmd, tmp_path)
        sub = argv[3]
        if sub == "monitor":            # serves until stopped: ask it for its snapshot, then stop it
            port = free_tcp_port()
            argv[argv.index("--web") + 1] = str(port)
            p = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            try:
                snap, deadline = None, time.monotonic() + 120
                while snap is None and time.monotonic() < deadline and p.poll() is None:
                    try:
                        with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/snapshot", timeout=5) as r:
                            snap = json.loads(r.read())
                    except OSError:
                        time.sleep(0.5)
                assert snap is not None, p.stderr.read() if p.poll() is not None else "no snapshot"
                assert {"sim_time", "agents_alive", "chp_kw", "setpoint_kw", "mean_air_c", "priority"} <= set(snap)
            finally:
                p.terminate()
                p.wait(30)
            continue
        if sub == "sweep":              # the example spec, at small sizes
            spec = tomllib.loads((REPO / argv[4]).read_text())
            assert spec["axes"], spec
            small = tmp_path / "sweep.toml"
            fixed = {**spec.get("sweep", {}), "days": 1, "buildings": 6}
            fixed.pop("data", None)
            axes = {k: v[:2] for k, v in spec["axes"].items()}
            import tomli_w
            small.write_text(tomli_w.dumps({"sweep": fixed, "axes": axes}))
            argv[4] = str(small)
        _run(argv)
    assert (tmp_path / "runs/fqi3/summary.json").is_file()
    assert any((tmp_path / "runs/fqi3/figures").glob("*.png"))
    assert json.loads((tmp_path / "runs/swarm1/summary.json").read_text())["mode"] == "swarm"
    assert (tmp_path / "runs/sweep/results.csv").is_file()
