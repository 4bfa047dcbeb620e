"""The aggregator's durable journal: every transition, every daily policy and the aggregator's state.

One SQLite database in WAL mode (`RUN_DIR/journal.sqlite`), written by the swarm's aggregator node
after each dispatch step and *before* that step's messages go out:

    transitions(seq, step, day, quarter, x, u, c, power_kw, x_next)   one row per control step, append-only
    policies(day, step, model)                                        the policy fitted for each day (pickle)
    checkpoints(step, day, quarter, state, messages)                  the light state after a step + what it sent

A step's rows are one SQLite transaction: after `kill -9` the journal holds every step whose
messages could have been seen, and nothing half-written. Commits that add a transition (one per
control step, i.e. per quarter hour) are fsynced (`synchronous=FULL`); the per-minute checkpoints
between them use `synchronous=NORMAL`, which in WAL mode survives a crash of the process (only a
power cut may roll them back, to the last control step).

`snapshot`/`restore` split an AggregatorLogic into the light state (dispatcher, state history,
controller scalars and random generator: a few kB, pickled each step) and the heavy parts kept in
their own tables (transitions, policy) or reloaded from the run's inputs.
"""
from __future__ import annotations

import copy
import json
import pickle
import sqlite3
from dataclasses import dataclass
from pathlib import Path

import numpy as np

JOURNAL_SCHEMA = 1
KEEP_QUARTER_CHECKPOINTS = 4
"""Checkpoints kept at quarter ends besides the latest (a whole-run resume goes back to one of them)."""


class JournalError(RuntimeError):
    """The journal file is missing, of another run, or damaged."""


@dataclass
class Checkpoint:
    step: int
    day: int
    quarter: int
    state: bytes
    messages: list[bytes]


def snapshot(logic) -> bytes:
    """The light state of an AggregatorLogic: everything but the inputs, the transitions and the policy."""
    ctl = copy.copy(logic.controller)
    for heavy in ("model", "tuples"):
        if hasattr(ctl, heavy):
            setattr(ctl, heavy, None)
    light = copy.copy(logic)
    light.controller = ctl
    light.inputs = None
    light.lam_all = None
    return pickle.dumps(light, protocol=pickle.HIGHEST_PROTOCOL)


def restore(state: bytes, inputs, lam_all: np.ndarray, transitions, model):
    """An AggregatorLogic from `snapshot` output and its heavy parts."""
    logic = pickle.loads(state)
    logic.inputs = inputs
    logic.lam_all = lam_all
    ctl = logic.controller
    if transitions is not None:
        ctl.tuples = transitions
    if hasattr(ctl, "model"):
        ctl.model = model
    return logic


def _vec(b: bytes) -> np.ndarray:
    return np.frombuffer(b, dtype=np.float64).copy()


class Journal:
    """Append-only record of one aggregator run (see the module docstring)."""

    def __init__(self, path: Path | str, meta: dict | None = None, resume: bool = False):
        self.path = Path(path)
        if resume and not self.path.is_file():
            raise JournalError(f"{self.path}: no journal to resume from")
        if not resume and self.path.exists():
            raise JournalError(f"{self.path}: a journal exists already (resume it, or pick another run folder)")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            self.db = sqlite3.connect(self.path, isolation_level=None, check_same_thread=False)
            mode = self.db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
            self.db.executescript("""
                CREATE TABLE IF NOT EXISTS meta(key TEXT PRIMARY KEY, value TEXT NOT NULL);
                CREATE TABLE IF NOT EXISTS transitions(seq INTEGER PRIMARY KEY, step INTEGER NOT NULL,
                    day INTEGER NOT NULL, quarter INTEGER NOT NULL, x BLOB NOT NULL, u REAL NOT NULL,
                    c REAL NOT NULL, power_kw REAL NOT NULL, x_next BLOB NOT NULL);
                CREATE TABLE IF NOT EXISTS policies(day INTEGER PRIMARY KEY, step INTEGER NOT NULL, model BLOB);
                CREATE TABLE IF NOT EXISTS checkpoints(step INTEGER PRIMARY KEY, day INTEGER NOT NULL,
                    quarter INTEGER NOT NULL, quarter_end INTEGER NOT NULL, state BLOB NOT NULL,
                    messages BLOB NOT NULL);
            """)
        except sqlite3.DatabaseError as e:
            raise JournalError(f"{self.path}: not a journal ({e})") from None
        if mode.lower() != "wal":
            raise JournalError(f"{self.path}: the file system refuses SQLite's WAL mode ({mode})")
        stored = dict(self.db.execute("SELECT key, value FROM meta").fetchall())
        if resume:
            if stored.get("schema") != str(JOURNAL_SCHEMA):
                raise JournalError(f"{self.path}: journal schema {stored.get('schema')!r}, "
                                   f"this version reads {JOURNAL_SCHEMA}")
            if meta is not None:
                want = json.loads(stored.get("run", "{}"))
                diff = sorted(k for k in set(want) | set(meta) if want.get(k) != meta.get(k))
                if diff:
                    raise JournalError(f"{self.path}: journal of another run (differs in {', '.join(diff)})")
        else:
            self.db.execute("BEGIN")
            self.db.execute("INSERT INTO meta VALUES ('schema', ?)", (str(JOURNAL_SCHEMA),))
            self.db.execute("INSERT INTO meta VALUES ('run', ?)", (json.dumps(meta or {}, sort_keys=True),))
            self.db.execute("COMMIT")
        self._sync = None

    # ------------------------------------------------------------------ writing
    def _synchronous(self, level: str) -> None:
        if self._sync != level:
            self.db.execute(f"PRAGMA synchronous={level}")
            self._sync = level

    def commit_step(self, step: int, day: int, quarter: int, quarter_end: bool, state: bytes,
                    messages: list[bytes], transitions: list[tuple] = (), policy: tuple[int, object] | None = None
                    ) -> None:
        """One dispatch step, atomically: its new transitions (x, u, c, power_kw, x_next, day, quarter),
        the policy fitted in it (day, model), the light state after it and the messages it sends."""
        self._synchronous("FULL" if transitions or policy is not None else "NORMAL")
        db = self.db
        db.execute("BEGIN")
        try:
            for x, u, c, p, xn, d, q in transitions:
                db.execute("INSERT INTO transitions(step, day, quarter, x, u, c, power_kw, x_next) "
                           "VALUES (?,?,?,?,?,?,?,?)",
                           (step, int(d), int(q), np.asarray(x, np.float64).tobytes(), float(u), float(c), float(p),
                            np.asarray(xn, np.float64).tobytes()))
            if policy is not None:
                db.execute("INSERT OR REPLACE INTO policies VALUES (?,?,?)",
                           (int(policy[0]), step, pickle.dumps(policy[1], protocol=pickle.HIGHEST_PROTOCOL)))
            db.execute("INSERT OR REPLACE INTO checkpoints VALUES (?,?,?,?,?,?)",
                       (step, day, quarter, int(quarter_end), state, pickle.dumps(list(messages))))
            # keep the latest checkpoint and the last few quarter ends
            db.execute("DELETE FROM checkpoints WHERE step < ? AND quarter_end = 0", (step,))
            if quarter_end:
                db.execute("DELETE FROM checkpoints WHERE quarter_end = 1 AND step NOT IN (SELECT step FROM "
                           "checkpoints WHERE quarter_end = 1 ORDER BY step DESC LIMIT ?)", (KEEP_QUARTER_CHECKPOINTS,))
            db.execute("COMMIT")
        except BaseException:
            db.execute("ROLLBACK")
            raise

    # ------------------------------------------------------------------ reading
    def latest(self, at_or_before: int | None = None) -> Checkpoint | None:
        """The newest checkpoint (at or before step `at_or_before` if given)."""
        sql = "SELECT step, day, quarter, state, messages FROM checkpoints"
        args: tuple = ()
        if at_or_before is not None:
            sql += " WHERE step <= ?"
            args = (at_or_before,)
        row = self.db.execute(sql + " ORDER BY step DESC LIMIT 1", args).fetchone()
        if row is None:
            return None
        return Checkpoint(row[0], row[1], row[2], row[3], pickle.loads(row[4]))

    def transitions(self, feature_names, up_to_step: int | None = None):
        """The recorded transitions as aggregator.controllers.Transitions (in the order they were made)."""
        from dhn.aggregator.controllers import Transitions
        t = Transitions(tuple(feature_names))
        sql = "SELECT x, u, c, power_kw, x_next, day FROM transitions"
        args: tuple = ()
        if up_to_step is not None:
            sql += " WHERE step <= ?"
            args = (up_to_step,)
        for x, u, c, p, xn, d in self.db.execute(sql + " ORDER BY seq", args):
            t.add(_vec(x), u, c, p, _vec(xn), d)
        return t

    def count_transitions(self) -> int:
        return int(self.db.execute("SELECT COUNT(*) FROM transitions").fetchone()[0])

    def policy(self, up_to_step: int | None = None):
        """The newest policy (fitted at or before step `up_to_step`), or None."""
        sql = "SELECT model FROM policies"
        args: tuple = ()
        if up_to_step is not None:
            sql += " WHERE step <= ?"
            args = (up_to_step,)
        row = self.db.execute(sql + " ORDER BY day DESC LIMIT 1", args).fetchone()
        return None if row is None or row[0] is None else pickle.loads(row[0])

    def truncate_after(self, step: int) -> None:
        """Forget everything recorded after step `step` (a whole-run resume replays from there)."""
        self._synchronous("FULL")
        self.db.execute("BEGIN")
        for table in ("transitions", "policies", "checkpoints"):
            self.db.execute(f"DELETE FROM {table} WHERE step > ?", (step,))
        self.db.execute("COMMIT")

    def close(self) -> None:
        self.db.close()
