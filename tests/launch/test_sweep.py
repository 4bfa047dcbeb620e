"""`dhn sweep` on real Ray: cells identical to `dhn simulate` alone, a killed worker, a killed sweep, bad
specs, the tables and the report, and (slow) a two-node cluster across network namespaces."""
from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from dhn.aggregator.choices import CONTROLLER_NAMES
from dhn.engine.stats import mean_std_ci95
from dhn.launch import cli
from dhn.launch.swarm_processes import terminate_all
from dhn.launch.sweep import CELL_TASK_NAME, load_spec, run_sweep, start_ray, validate
from tests.paths import REAL_DATA

pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("test_sweep")]

RAY = Path(sys.executable).with_name("ray")
DAYS = 3
BUILDINGS = 10


def controllers() -> list[str]:
    """default and the rule-based baseline where `dhn simulate` has it, else default and random."""
    return ["default", "rule" if "rule" in CONTROLLER_NAMES else "random"]


def write_spec(path: Path, axes: str, days: int = DAYS, extra: str = "") -> Path:
    data = f'data = "{REAL_DATA}"\n' if (REAL_DATA / "weather_2014.csv").exists() else ""
    path.write_text(f'[sweep]\ndays = {days}\nstart = "2014-01-06"\nbuildings = {BUILDINGS}\n{data}{extra}'
                    f'[axes]\n{axes}\n')
    return path


def grid_axes() -> str:
    return f"controller = {json.dumps(controllers())}\nseed = [0, 1, 2]"


def descendants(pid: int) -> list[int]:
    """Every process below `pid` (from /proc's parent links)."""
    children: dict[int, list[int]] = {}
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                ppid = int((p / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(p.name))
    out, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return ""


def in_session(sid: int) -> list[int]:
    """Live processes whose session id is `sid`."""
    out = []
    for p in Path("/proc").iterdir():
        if p.name.isdigit():
            try:
                fields = (p / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[3]) == sid and fields[0] != "Z":
                out.append(int(p.name))
    return out


def dhn_cmd(*args: str) -> list[str]:
    return [sys.executable, "-m", "dhn", *args]


@pytest.fixture(scope="module")
def ray_local():
    """One local Ray (2 CPUs) shared by the tests of this module; yields its address."""
    import ray
    started, _ = start_ray(num_cpus=2)
    yield ray.get_runtime_context().gcs_address
    if started:
        ray.shutdown()


@pytest.fixture(scope="module")
def reference(ray_local, tmp_path_factory):
    """The 2 controllers x 3 seeds x 3 days sweep, run once on the shared Ray."""
    d = tmp_path_factory.mktemp("sweep")
    spec = load_spec(write_spec(d / "spec.toml", grid_axes()))
    out = d / "out"
    o = run_sweep(spec, out, progress=False)
    assert o.failed == {} and o.ran == 6 and o.skipped == 0
    return spec, out


def cell_daily(out: Path, cell_id: str) -> bytes:
    return (out / "cells" / cell_id / "daily.csv").read_bytes()


def assert_same_cells(out: Path, ref: Path, ids) -> None:
    for cid in ids:
        assert cell_daily(out, cid) == cell_daily(ref, cid), cid
        a = json.loads((out / "cells" / cid / "summary.json").read_text())["daily"]
        b = json.loads((ref / "cells" / cid / "summary.json").read_text())["daily"]
        assert a == b, cid


# ------------------------------------------------------------------ the grid against `dhn simulate` alone
def test_cells_identical_to_simulate_alone(reference, tmp_path, capsys):
    spec, out = reference
    assert len(spec.cells) == 6 and len({c.cell_id for c in spec.cells}) == 6
    for c in spec.cells:
        alone = tmp_path / c.cell_id
        assert cli.main(["simulate", *c.argv, "--out", str(alone), "--quiet"]) == 0
        cell = out / "cells" / c.cell_id
        assert (alone / "daily.csv").read_bytes() == (cell / "daily.csv").read_bytes(), c.cell_id
        s_alone = json.loads((alone / "summary.json").read_text())
        s_cell = json.loads((cell / "summary.json").read_text())
        assert s_alone["daily"] == s_cell["daily"], c.cell_id
        assert {k: v for k, v in s_alone.items() if k != "wall_time_s"} == \
               {k: v for k, v in s_cell.items() if k != "wall_time_s"}
        with np.load(alone / "timeseries.npz") as ta, np.load(cell / "timeseries.npz") as tc:
            assert sorted(ta.files) == sorted(tc.files)
            for k in ta.files:
                assert np.array_equal(ta[k], tc[k], equal_nan=True), (c.cell_id, k)
        rec = json.loads((cell / "cell.json").read_text())
        assert rec["attempts"] == 1 and rec["argv"] == list(c.argv)
    capsys.readouterr()
    # the seeds differ (the plant's buildings are drawn from the seed), so the grid is not one run six times
    costs = {json.loads((out / "cells" / c.cell_id / "summary.json").read_text())["daily"][0]["cost_eur"]
             for c in spec.cells}
    assert len(costs) == 6


def test_results_and_table(reference):
    import csv
    spec, out = reference
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert list(rows[0]) == ["cell", "controller", "seed", "days", "cost_eur", "heat_mwh", "peak_kw",
                             "comfort_violation_kh", "wall_time_s"]
    assert [r["cell"] for r in rows] == [c.cell_id for c in spec.cells]
    for r in rows:
        daily = json.loads((out / "cells" / r["cell"] / "summary.json").read_text())["daily"]
        assert int(r["days"]) == DAYS == len(daily)
        assert float(r["cost_eur"]) == sum(d["cost_eur"] for d in daily)
        assert float(r["peak_kw"]) == max(d["peak_kw"] for d in daily)
        assert float(r["comfort_violation_kh"]) == sum(d["comfort_violation_kh"] for d in daily)
    table = list(csv.DictReader(open(out / "table.csv")))
    assert [t["controller"] for t in table] == controllers() and all(t["n"] == "3" for t in table)
    assert "seed" not in table[0]
    for t in table:
        vals = [float(r["heat_mwh"]) for r in rows if r["controller"] == t["controller"]]
        m = sum(vals) / 3
        s = math.sqrt(sum((v - m) ** 2 for v in vals) / 2)
        assert float(t["heat_mwh_mean"]) == pytest.approx(m, rel=1e-12)
        assert float(t["heat_mwh_std"]) == pytest.approx(s, rel=1e-12)
        assert float(t["heat_mwh_ci95"]) == pytest.approx(4.302652729911275 * s / math.sqrt(3), rel=1e-9)
    assert mean_std_ci95([1.0, 2.0, 3.0]) == pytest.approx((2.0, 1.0, 4.302652729911275 / math.sqrt(3)))
    assert math.isnan(mean_std_ci95([5.0])[2])


def test_report_on_sweep_folder(reference, capsys):
    spec, out = reference
    assert cli.main(["report", str(out)]) == 0
    printed = capsys.readouterr().out.split()
    png = out / "figures" / "sweep_comparison.png"
    assert str(png) in printed and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (out / "report.md").read_text()
    assert "6 of 6 cells finished" in md and "sweep_comparison.png" in md
    for ctl in controllers():
        assert f"| {ctl} | 3 |" in md


# ------------------------------------------------------------------ failures and resumption
def test_killed_worker_cell_reruns(reference, tmp_path):
    """kill -9 the Ray worker running a cell: the cell is retried and ends identical to the reference."""
    ref_spec, ref_out = reference
    ctl = controllers()[0]
    spec = load_spec(write_spec(tmp_path / "spec.toml", f'controller = ["{ctl}"]\nseed = [0, 1]'))
    assert {c.cell_id for c in spec.cells} <= {c.cell_id for c in ref_spec.cells}
    out = tmp_path / "out"
    box: dict = {}
    th = threading.Thread(target=lambda: box.update(o=run_sweep(spec, out, progress=False)))
    th.start()
    victim = None
    deadline = time.monotonic() + 120
    while victim is None and time.monotonic() < deadline and th.is_alive():
        for pid in descendants(os.getpid()):
            if cmdline(pid).startswith(f"ray::{CELL_TASK_NAME}"):
                victim = pid
                break
        time.sleep(0.05)
    assert victim is not None, "no Ray worker was seen running a cell"
    os.kill(victim, signal.SIGKILL)
    th.join(300)
    assert not th.is_alive()
    o = box["o"]
    assert o.failed == {} and o.ran == 2
    assert sorted(o.attempts.values()) == [1, 2]          # exactly the killed cell ran twice
    recs = [json.loads((out / "cells" / c.cell_id / "cell.json").read_text()) for c in spec.cells]
    assert sorted(r["attempts"] for r in recs) == [1, 2]
    assert victim not in [r["pid"] for r in recs if r["attempts"] == 2]
    assert_same_cells(out, ref_out, [c.cell_id for c in spec.cells])


def _finished_cells(cells: Path) -> list[Path]:
    """The summaries of finished cells (a cell being written is `.<id>.partial-<pid>/`: pathlib's `*` matches it)."""
    return [p for p in cells.glob("*/summary.json") if not p.parent.name.startswith(".")]


def test_killed_sweep_resumes_without_recomputing(reference, ray_local, tmp_path):
    """kill -9 the whole `dhn sweep` (driver and the Ray it started), rerun: finished cells stay as they are."""
    ref_spec, ref_out = reference
    ctl = controllers()[0]
    spec_path = write_spec(tmp_path / "spec.toml", f'controller = ["{ctl}"]\nseed = [0, 1, 2]')
    ids = [c.cell_id for c in load_spec(spec_path).cells]
    assert set(ids) <= {c.cell_id for c in ref_spec.cells}
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(dhn_cmd("sweep", str(spec_path), "--out", str(out), "--cpus", "2", "--quiet"),
                            cwd=tmp_path, env=env, start_new_session=True, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    cells = out / "cells"
    deadline = time.monotonic() + 240
    finished: list[Path] = []
    while time.monotonic() < deadline and proc.poll() is None:
        finished = _finished_cells(cells) if cells.is_dir() else []
        if finished:
            break
        time.sleep(0.1)
    assert proc.poll() is None and finished, proc.stdout.read().decode() if proc.poll() is not None else "timeout"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(30)
    proc.stdout.close()
    for _ in range(100):                                   # the sweep's Ray goes with it
        if not in_session(proc.pid):
            break
        time.sleep(0.1)
    assert in_session(proc.pid) == [], [cmdline(p) for p in in_session(proc.pid)]
    assert not (out / "results.csv").exists()
    done = {p.parent.name: (p.stat().st_ino, p.stat().st_mtime_ns, p.read_bytes()) for p in _finished_cells(cells)}
    assert 1 <= len(done) < 3
    # rerun (on the module's Ray, joined by --address)
    r = subprocess.run(dhn_cmd("sweep", str(spec_path), "--out", str(out), "--address", ray_local, "--quiet"),
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=400)
    assert r.returncode == 0, r.stderr
    line = json.loads(r.stdout.strip().splitlines()[-1])
    assert line["skipped"] == len(done) and line["ran"] == 3 - len(done) and line["failed"] == 0
    assert f"{len(done)} of 3 cells already finished" in r.stderr
    for cid, (ino, mtime, data) in done.items():
        p = cells / cid / "summary.json"
        assert (p.stat().st_ino, p.stat().st_mtime_ns, p.read_bytes()) == (ino, mtime, data), cid
    assert_same_cells(out, ref_out, ids)
    assert (out / "results.csv").read_text().count("\n") == 4
    assert not [p for p in cells.iterdir() if p.name.startswith(".")]     # a half-moved cell is cleared


def test_cell_failing_every_attempt_is_reported(ray_local, tmp_path, capsys):
    """A cell that fails on every attempt is tried --max-attempts times, listed in failed.json, exit 1."""
    if not (REAL_DATA / "weather_2014.csv").exists():
        pytest.skip("needs shared/data/belgium-2014 to copy")
    ctl = controllers()[0]
    # --data exists when the spec is checked and vanishes before the cells run: every attempt fails
    data = tmp_path / "data"
    shutil.copytree(REAL_DATA, data)
    spec_path = tmp_path / "spec.toml"
    spec_path.write_text(f'[sweep]\ndays = 1\nstart = "2014-01-06"\nbuildings = {BUILDINGS}\ndata = "{data}"\n'
                         f'[axes]\ncontroller = ["{ctl}"]\n')
    spec = load_spec(spec_path)
    validate(spec)
    shutil.rmtree(data)
    from dhn.launch.sweep import run_cells
    out = tmp_path / "out"
    (out / "cells").mkdir(parents=True)
    o = run_cells(spec, out, max_attempts=2, progress=False)
    (cid,) = [c.cell_id for c in spec.cells]
    assert o.ran == 0 and list(o.failed) == [cid] and o.failed[cid]["attempts"] == 2
    assert "DataError" in o.failed[cid]["error"] or "data" in o.failed[cid]["error"]
    assert not (out / "cells" / cid).exists()


# ------------------------------------------------------------------ bad specs
@pytest.mark.parametrize("body, key", [
    ('[sweep]\ndays = 1\n[axes]\ncolour = ["red"]\n', "[axes] colour"),
    ('[sweep]\ndays = 1\n[axes]\nseed = []\n', "[axes] seed"),
    ('[sweep]\ndays = 1\n[axes]\nseed = 3\n', "[axes] seed"),
    ('[sweep]\nstart = "2014-01-06"\n[axes]\ndays = [1, 0]\n', "[axes] days"),
    ('[sweep]\ndays = 1\n[axes]\ncontroller = ["default", "nope"]\n', "[axes] controller"),
    ('[sweep]\ndays = 1\nbuildings = "ten"\n[axes]\nseed = [0]\n', "[sweep] buildings"),
    ('[sweep]\ndays = 1\nout = "x"\n[axes]\nseed = [0]\n', "[sweep] out"),
    ('[sweep]\ndays = 1\nplant_dt = 7\n[axes]\nseed = [0]\n', "[sweep] plant_dt"),
    ('[sweep]\ndays = 1\nno_mpc = "yes"\n[axes]\nseed = [0]\n', "[sweep] no_mpc"),
    ('[sweep]\ndays = 1\n[axes]\nseed = [0]\n[extra]\nx = 1\n', "[extra]"),
    ('[sweep]\ndays = 1\nseed = 1\n[axes]\nseed = [0]\n', "[axes] seed"),
    ('[sweep]\ndays = 1\n[axes]\nstart = ["2014-01-06", "2014-13-01"]\n', "[axes] start"),
    ('[sweep]\ndays = 1\n[axes]\nscenario = ["no-such-scenario.toml"]\n', "[axes] scenario"),
])
def test_bad_spec_fails_before_any_cell(tmp_path, capsys, body, key):
    spec = tmp_path / "spec.toml"
    spec.write_text(body)
    out = tmp_path / "out"
    assert cli.main(["sweep", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("dhn: error: ") and key in err[0], err
    assert not out.exists()


def test_bad_spec_exit_code_from_the_command(tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text('[sweep]\ndays = 1\n[axes]\ncontroller = ["default", "bogus"]\n')
    r = subprocess.run(dhn_cmd("sweep", str(spec), "--out", str(tmp_path / "out")), capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "[axes] controller" in lines[0] and "bogus" in lines[0], r.stderr
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------ two nodes in two network namespaces
def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True)


def _netns_available() -> str | None:
    if os.geteuid() != 0:
        return "network namespaces need root"
    if shutil.which("ip") is None:
        return "no `ip` command (iproute2)"
    probe = f"dhnswp{os.getpid()}"
    try:
        _ip("netns", "add", probe)
    except (subprocess.CalledProcessError, OSError) as e:
        return f"`ip netns add` failed: {getattr(e, 'stderr', e)}".strip()
    _ip("netns", "del", probe)
    return None


def _kill_in_netns(ns: str) -> None:
    """SIGKILL what is left in a network namespace this test created (all of it started by the test)."""
    r = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True)
    for pid in r.stdout.split():
        try:
            os.kill(int(pid), signal.SIGKILL)
        except ProcessLookupError:
            pass


def _start_node(ns: str, args: list[str], env: dict, log: Path, tries: int = 3) -> subprocess.Popen:
    """`ray start ARGS --block` in namespace `ns` until it reports its node up; tried again when its raylet
    aborts at start-up (a fixed 15 s for its agents, too short on a loaded host: ray-project/ray#65983)."""
    cmd = ["ip", "netns", "exec", ns, str(RAY), "start", *args, "--block"]
    for _ in range(tries):
        with open(log, "w") as f:
            proc = subprocess.Popen(cmd, env=env, stdout=f, stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 300
        while proc.poll() is None and time.monotonic() < deadline:
            if "block forever" in log.read_text():
                return proc
            time.sleep(0.5)
        if proc.poll() is None:
            proc.terminate()
            proc.wait(60)
        _kill_in_netns(ns)
    raise AssertionError(f"ray start {' '.join(args)} did not start in {tries} tries: {log.read_text()[-2000:]}")


@pytest.mark.slow
def test_two_node_cluster_in_network_namespaces(reference, tmp_path):
    """Ray head in one network namespace, a worker node in another (a veth pair 10.231.N.1 <-> .2 that only
    these namespaces hold); the same sweep gives the same cells, and cells ran on both nodes."""
    why = _netns_available()
    if why:
        pytest.skip(why)
    ref_spec, ref_out = reference
    tag = os.getpid() % 10000
    ns_head, ns_work, veth_h, veth_w = f"dhnswh{tag}", f"dhnsww{tag}", f"dswh{tag}", f"dsww{tag}"
    subnet = 10 + os.getpid() % 240
    ip_head, ip_work = f"10.231.{subnet}.1", f"10.231.{subnet}.2"
    port = 6390
    procs: list[subprocess.Popen] = []
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0", "RAY_agent_register_timeout_ms": "120000"}
    try:
        _ip("netns", "add", ns_head)
        _ip("netns", "add", ns_work)
        _ip("link", "add", veth_h, "type", "veth", "peer", "name", veth_w)
        for ns, dev, addr in ((ns_head, veth_h, ip_head), (ns_work, veth_w, ip_work)):
            _ip("link", "set", dev, "netns", ns)
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "link", "set", dev, "up")
            _ip("-n", ns, "route", "add", "default", "dev", dev)    # Ray finds its node address by a route
        logs = tmp_path / "logs"
        logs.mkdir()
        procs.append(_start_node(ns_head, ["--head", "--node-ip-address", ip_head, "--port", str(port), "--num-cpus",
                                           "1", "--include-dashboard", "false", "--disable-usage-stats"],
                                 env, logs / "head.log"))
        procs.append(_start_node(ns_work, ["--address", f"{ip_head}:{port}", "--node-ip-address", ip_work,
                                           "--num-cpus", "1", "--disable-usage-stats"], env, logs / "worker.log"))
        wait = ("import ray,time,sys\nray.init(address=sys.argv[1],logging_level='WARNING')\n"
                "t=time.monotonic()\nwhile sum(n['Alive'] for n in ray.nodes())<2 and time.monotonic()-t<240:\n"
                " time.sleep(0.5)\nprint(sorted(n['NodeManagerAddress'] for n in ray.nodes() if n['Alive']))")
        r = subprocess.run(["ip", "netns", "exec", ns_head, sys.executable, "-c", wait, f"{ip_head}:{port}"],
                           env=env, capture_output=True, text=True, timeout=400)
        assert r.returncode == 0 and f"'{ip_head}', '{ip_work}'" in r.stdout, (r.stdout, r.stderr,
                                                                               (logs / "worker.log").read_text())
        spec_path = write_spec(tmp_path / "spec.toml", grid_axes())
        out = tmp_path / "out"
        r = subprocess.run(["ip", "netns", "exec", ns_head, *dhn_cmd("sweep", str(spec_path), "--out", str(out),
                                                                      "--address", f"{ip_head}:{port}", "--quiet")],
                           env=env, capture_output=True, text=True, timeout=900, cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        assert json.loads(r.stdout.strip().splitlines()[-1])["ran"] == 6
        assert_same_cells(out, ref_out, [c.cell_id for c in ref_spec.cells])
        nodes = [json.loads((out / "cells" / c.cell_id / "cell.json").read_text())["node_ip"]
                 for c in ref_spec.cells]
        assert set(nodes) == {ip_head, ip_work}, nodes
    finally:
        terminate_all(list(reversed(procs)), 60)   # `ray start --block` stops its node's processes on SIGTERM
        for ns in (ns_head, ns_work):
            _kill_in_netns(ns)
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)
