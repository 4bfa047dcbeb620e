"""Records without pickle (dhn.records): round trips, bit-identical reloaded policies, refused crafted files."""
from __future__ import annotations

import ast
import datetime as dt
import os
import pickle
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dhn.records import RecordError, pack, read_record, unpack, write_record
from tests.launch.test_persistence import _logic
from tests.paths import REPO

PACKAGE_DIRS = ("agents", "plant_sim", "aggregator", "launch", "dhn")


class _Payload:
    """Unpickling this creates the file `marker`: the proof that a loader ran code from the record."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _one_line_naming(err: Exception, name: str) -> None:
    msg = str(err)
    assert name in msg and "\n" not in msg, msg


def test_tree_round_trip_keeps_types_and_bits(tmp_path):
    g = np.random.default_rng(7)
    g.random(3)
    tree = {"f": 0.1 + 0.2, "i": np.int64(3), "b": np.bool_(True), "none": None, "s": "x",
            "nan": float("nan"), "inf": -np.inf, "t": (1, "two", (3.0,)), "int_keys": {1: "a", 2: [1, 2]},
            "dollar": {"$array": 1}, "bytes": b"\x00\xff" * 10, "floats": [float(x) for x in g.random(40)],
            "small": np.arange(6, dtype=np.float32).reshape(2, 3), "big": g.normal(size=(300, 7)),
            "names": np.array(["quarter_hour", "mean_air_c"]), "flags": np.array([True, False]), "rng": g,
            "rows": [np.array([20.5, 3.0]), np.array([19.9, -1.0])], "scalars": [np.array(1.5), np.array(2.5)]}
    nxt = np.random.Generator(np.random.PCG64())
    nxt.bit_generator.state = g.bit_generator.state
    expect = nxt.random(5)
    for back in (unpack(*pack(tree, "t"), "t", "here"), _via_file(tmp_path, tree)):
        assert back["f"] == tree["f"] and type(back["i"]) is int and back["b"] is True and back["none"] is None
        assert np.isnan(back["nan"]) and back["inf"] == -np.inf
        assert back["t"] == (1, "two", (3.0,)) and back["int_keys"] == {1: "a", 2: [1, 2]}
        assert back["dollar"] == {"$array": 1} and back["bytes"] == tree["bytes"] and back["floats"] == tree["floats"]
        for k in ("small", "big", "names", "flags"):
            assert back[k].dtype == tree[k].dtype and back[k].shape == tree[k].shape
            assert back[k].tobytes() == tree[k].tobytes() and back[k].flags.writeable
        assert np.array_equal(back["rng"].random(5), expect)      # the random stream continues
        for k in ("rows", "scalars"):
            assert isinstance(back[k], list) and all(type(r) is np.ndarray and r.flags.writeable for r in back[k])
            assert [r.tobytes() for r in back[k]] == [r.tobytes() for r in tree[k]]
    assert pack({"x": np.zeros(4)}, "t")[1] == b""          # small arrays stay in the JSON document
    with pytest.raises(TypeError, match="t.obj: a object"):
        pack({"obj": object()}, "t")
    with pytest.raises(RecordError, match="object"):
        pack({"o": np.array([None, 1], dtype=object)}, "t")


def _via_file(tmp_path, tree):
    path = tmp_path / "r.npz"
    write_record(path, tree, "t")
    with np.load(path, allow_pickle=False) as z:            # readable with numpy alone
        assert "__record__" in z.files
    return read_record(path, "t")


def test_crafted_record_files_are_refused_without_running_code(tmp_path):
    marker = tmp_path / "code-ran"
    good = tmp_path / "plant.npz"
    write_record(good, {"series": {"chp_kw": np.zeros(500)}}, "plant-result")
    cases = {"pickle.npz": pickle.dumps({"stats": _Payload(marker)}),               # a pickle under the new name
             "truncated.npz": good.read_bytes()[: len(good.read_bytes()) // 2],
             "empty.npz": b"",
             "garbage.npz": b"PK\x03\x04" + os.urandom(300)}
    buf = tmp_path / "objects.npz"                      # an npz holding a pickled object array
    np.savez(buf, __record__=np.frombuffer(b'{"schema":1,"kind":"plant-result","data":{"a":{"$array":"a0"}}}',
                                           np.uint8), a0=np.array([_Payload(marker)], dtype=object))
    cases["objects.npz"] = buf.read_bytes()
    for name, data in cases.items():
        p = tmp_path / name
        p.write_bytes(data)
        with pytest.raises(RecordError) as e:
            read_record(p, "plant-result")
        _one_line_naming(e.value, name)
    with pytest.raises(RecordError) as e:
        read_record(good, "aggregator-result")
    _one_line_naming(e.value, "plant.npz")
    with pytest.raises(RecordError) as e:
        read_record(tmp_path / "absent.npz", "plant-result")
    _one_line_naming(e.value, "absent.npz")
    assert not marker.exists()
    pickle.loads(cases["pickle.npz"])          # the payload is live: unpickling it would have left the marker
    assert marker.exists()


def _policy(baseline: bool):
    from dhn.aggregator.controllers import fit_arbitrage_q
    from dhn.aggregator.fqi import FittedQIteration
    rng = np.random.default_rng(0)
    actions = np.linspace(0.0, 1100.0, 12)
    if not baseline:   # the peak learner's kind: one ensemble, no known cost
        x = np.c_[rng.uniform(19.5, 20.5, 40), rng.uniform(-5, 10, 40)]
        u = rng.choice(actions, 40)
        return FittedQIteration(actions=actions, strategy="full", n_iterations=1, n_estimators=20, min_samples_leaf=2,
                                random_state=4).fit(x, u, u * 0.3 - x[:, 1], x, np.ones(40, bool)), x
    n = 96 * 3
    x = np.c_[np.tile(np.arange(96), 3), rng.uniform(19.5, 20.5, n), rng.uniform(-5, 10, n), rng.uniform(19, 21, n)]
    xn = x.copy()
    xn[:, 0] = (x[:, 0] + 1) % 96
    u = rng.choice(actions, n)
    # the shipped arbitrage fit (V + A ensembles, the price as known cost rate), with fewer trees
    return fit_arbitrage_q(actions, x, u, u * 0.9 + rng.normal(0, 10, n), xn, rng.uniform(20, 60, 96), 3,
                           n_estimators=10, n_refine=2), x


@pytest.mark.parametrize("baseline", [True, False], ids=["arbitrage", "peak"])
def test_reloaded_policy_predicts_bit_identically(tmp_path, baseline):
    from dhn.aggregator.forest import ArrayForest
    from dhn.aggregator.policy_io import load_policy, save_policy
    model, x = _policy(baseline)
    save_policy(tmp_path / "policy.npz", model)
    back = load_policy(tmp_path / "policy.npz")
    forests = [back.estimator_] if isinstance(back.estimator_, ArrayForest) else [back.estimator_.base,
                                                                                   back.estimator_.residual]
    assert all(isinstance(f, ArrayForest) for f in forests)        # no sklearn object in the reloaded policy
    rng = np.random.default_rng(9)
    probe = x + rng.normal(0, 0.7, x.shape)
    if baseline:
        probe[:, 0] = rng.integers(0, 96, len(x))
    for xs in (x, probe, x[:1]):
        a, b = model.q_values(xs), back.q_values(xs)
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes()          # to the last bit
        assert np.array_equal(model.greedy(xs), back.greedy(xs))
    r1, r2 = np.random.default_rng(3), np.random.default_rng(3)
    for i in range(40):
        assert model.boltzmann(probe[i:i + 1], 2.0, r1) == back.boltzmann(probe[i:i + 1], 2.0, r2)
    assert back.q_spread_ == model.q_spread_ and np.array_equal(back.actions_, model.actions_)
    assert back.get_params()["random_state"] == model.get_params()["random_state"]


def test_tampered_forest_arrays_are_refused(tmp_path):
    from dhn.aggregator.policy_io import load_policy, save_policy
    model, _ = _policy(False)
    path = tmp_path / "policy.npz"
    save_policy(path, model)
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    doc = bytes(arrays["__record__"]).decode()
    for key, spoil in (("left", lambda a: np.where(a > 0, 0, a)),          # a child pointing back at the root: a loop
                       ("feature", lambda a: np.where(a >= 0, 99, a))):    # a feature the model does not have
        name = next(k for k in arrays if k != "__record__" and f'"{key}":{{"$array":"{k}"}}' in doc)
        bad = dict(arrays, **{name: spoil(arrays[name]).astype(arrays[name].dtype)})
        p = tmp_path / f"bad-{key}.npz"
        np.savez(p, **bad)
        with pytest.raises(RecordError) as e:
            load_policy(p)
        _one_line_naming(e.value, p.name)


def test_plant_checkpoint_continues_bit_for_bit(tmp_path):
    from dhn.agents.thermostat import Hysteresis
    from dhn.plant_sim import checkpoint as ck
    from dhn.plant_sim.catalog import load_data_and_scenario
    from dhn.plant_sim.plant import Plant
    from dhn.plant_sim.recorder import QuarterRecorder
    inputs, scenario = load_data_and_scenario(None, None, 6)
    row = inputs.row_of(dt.date(2014, 1, 1))

    def fresh():
        p = Plant(scenario, inputs, row, seed=0)
        return p, QuarterRecorder(1, p.b.n), Hysteresis(p.air_c.copy())

    def run(p, rec, wd, n):
        for _ in range(n):
            p.step(wd.update(p.air_c))
            rec.after_step(p)
            if p.step_index % 15 == 0:
                rec.end_quarter(p, 100.0, 0.5)

    p, rec, wd = fresh()
    run(p, rec, wd, 40)
    cp = ck.PlantCheckpoints(tmp_path / "plant.sqlite")
    cp.save(39, 1, {"plant": ck.plant_state(p), "rec": rec.to_state(), "watchdog": ck.object_state(wd),
                    "next_quarter": 2, "wall_s": 1.5, "stats": {"joins": 3}})
    cp.close()
    p2, rec2, wd2 = fresh()
    step, quarter, st = ck.PlantCheckpoints(tmp_path / "plant.sqlite", resume=True).latest(p2)
    ck.load_plant_state(p2, st["plant"])
    rec2.load_state(st["rec"])
    ck.load_object_state(wd2, st["watchdog"])
    assert (step, quarter, st["stats"]) == (39, 1, {"joins": 3}) and p2.inputs is inputs
    run(p, rec, wd, 50)
    run(p2, rec2, wd2, 50)
    for k, v in vars(p).items():
        if isinstance(v, np.ndarray):
            assert v.tobytes() == getattr(p2, k).tobytes(), k
    assert p.meters == p2.meters and p.chp_w == p2.chp_w
    for k in rec.series:
        assert rec.series[k].tobytes() == rec2.series[k].tobytes(), k
    # the state of a plant with other attributes (another version of the class) is refused, naming the file
    db = sqlite3.connect(tmp_path / "plant.sqlite")
    doc = db.execute("SELECT state FROM checkpoints").fetchone()[0]
    db.execute("UPDATE checkpoints SET state = ?", (doc.replace('"air_c":', '"air_temp_c":', 1),))
    db.commit()
    db.close()
    with pytest.raises(ck.CheckpointError) as e:
        ck.PlantCheckpoints(tmp_path / "plant.sqlite", resume=True).latest(fresh()[0])
    _one_line_naming(e.value, "plant.sqlite")
    assert "air_temp_c" in str(e.value)


def _resumable_run(tmp_path: Path) -> Path:
    """A run folder as `dhn swarm` leaves it after a crash: run.json and a journal with one checkpoint."""
    from dhn.aggregator.journal import Journal, snapshot
    from dhn.engine.simulate import RunConfig
    from dhn.launch.swarm import SwarmOptions, journal_path, save_run
    out = tmp_path / "run"
    cfg = RunConfig(controller="random", objective="arbitrage", days=1, start=dt.date(2014, 1, 1), out=out,
                    buildings=4, seed=0, progress=False, mpc=False)
    save_run(cfg, SwarmOptions())
    from dhn.launch.swarm import plant_checkpoint_path
    from dhn.plant_sim.checkpoint import PlantCheckpoints
    j = Journal(journal_path(out), {"any": 1})
    j.commit_step(3, 0, 0, False, snapshot(_logic("random", 1)), [("clearing", b"c")])
    j.close()
    pc = PlantCheckpoints(plant_checkpoint_path(out))      # the plant's quarter end the run continues from
    pc.save(3, 0, {"plant": {}, "rec": {}, "watchdog": {}, "next_quarter": 1, "wall_s": 0.0})
    pc.close()
    return out


def test_swarm_resume_refuses_a_tampered_journal_with_one_line(tmp_path):
    """`dhn swarm --resume` reads the records back before it starts a process: a checkpoint row replaced by a
    pickle with a malicious __reduce__ ends in one line naming the file, exit 2; so does a truncated journal."""
    from dhn.launch.swarm import check_resume_records
    marker = tmp_path / "code-ran"
    out = _resumable_run(tmp_path / "pickle")
    db = sqlite3.connect(out / "journal.sqlite")
    db.execute("UPDATE checkpoints SET state = ?, messages = ?",
               (pickle.dumps(_Payload(marker)), pickle.dumps([_Payload(marker)])))
    db.commit()
    db.close()
    r = subprocess.run([sys.executable, "-m", "dhn", "swarm", "--resume", str(out), "--quiet"], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr[-2000:]
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "journal.sqlite" in lines[0], r.stderr[-2000:]
    assert not marker.exists()
    for name in ("journal.sqlite", "plant.sqlite"):
        out = _resumable_run(tmp_path / name)
        data = (out / name).read_bytes()
        (out / name).write_bytes(data[: len(data) // 3])
        with pytest.raises(Exception) as e:
            check_resume_records(out)
        assert type(e.value).__name__ == "InputError"          # the CLI's one-line error, exit 2
        _one_line_naming(e.value, name)


_PICKLERS = {"pickle", "_pickle", "cPickle", "cloudpickle", "dill", "shelve", "marshal", "joblib.numpy_pickle"}


def _pickle_uses(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(), str(path))
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [a.name for a in node.names if a.name.split(".")[0] in _PICKLERS or a.name in _PICKLERS]
        elif isinstance(node, ast.ImportFrom) and node.module:
            if node.module.split(".")[0] in _PICKLERS or node.module in _PICKLERS:
                found.append(node.module)
            elif node.module == "joblib" and any(a.name in ("load", "dump") for a in node.names):
                found.append("joblib.load/dump")
        elif isinstance(node, ast.keyword) and node.arg == "allow_pickle":
            if not (isinstance(node.value, ast.Constant) and node.value.value is False):
                found.append("allow_pickle not False")
        elif isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "joblib" \
                and node.attr in ("load", "dump"):
            found.append("joblib.load/dump")
    return [f"{path.relative_to(REPO)}:{f}" for f in found]


def test_no_module_of_the_package_imports_pickle():
    files = [p for d in PACKAGE_DIRS for p in sorted((Path(REPO) / d).rglob("*.py"))]
    assert len(files) > 40
    bad = [u for p in files for u in _pickle_uses(p)]
    assert bad == [], bad
    # the scan does find what it looks for
    probe = Path(REPO) / "tests" / "test_records.py"
    assert any("pickle" in u for u in _pickle_uses(probe))
