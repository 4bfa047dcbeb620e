"""The aggregator's durable journal: every transition, every daily policy and the aggregator's state.

One SQLite database in WAL mode (`RUN_DIR/journal.sqlite`), written by the swarm's aggregator node
after each dispatch step and *before* that step's messages go out:

    transitions(seq, step, day, quarter, x, u, c, power_kw, x_next)   one row per control step, append-only
    policies(day, step, model, arrays)                                the policy fitted for each day
    checkpoints(step, day, quarter, quarter_end, state, arrays, messages)  the light state after a step + what it sent

A step's rows are one SQLite transaction: after `kill -9` the journal holds every step whose
messages could have been seen, and nothing half-written. Commits that add a transition (one per
control step, i.e. per quarter hour) are fsynced (`synchronous=FULL`); the per-minute checkpoints
between them use `synchronous=NORMAL`, which in WAL mode survives a crash of the process (only a
power cut may roll them back, to the last control step).

`snapshot`/`restore` split an AggregatorLogic into the light state (dispatcher, state history,
controller scalars and random generator: a few kB each step, `AggregatorLogic.to_state`) and the
heavy parts kept in their own tables (transitions, policy) or reloaded from the run's inputs.

Nothing is pickled: `state`/`model` hold dhn.records JSON documents (kinds "aggregator-state",
"fqi-policy": the trees' arrays, aggregator.policy_io.policy_state), `arrays` their npz blob (empty when
every array is small), `messages` a JSON document of the (kind, payload bytes) pairs. A damaged or
tampered row is refused with a JournalError naming the file, and no code is run to read it.
"""
from __future__ import annotations

import functools
import json
import sqlite3
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dhn.aggregator.controllers import Transitions
from dhn.aggregator.policy_io import POLICY_KIND, policy_from_state, policy_state
from dhn.errors import DhnError
from dhn.records import RecordError, pack, unpack

JOURNAL_SCHEMA = 2
"""2: JSON + npz columns (dhn.records) instead of pickles."""
KEEP_QUARTER_CHECKPOINTS = 4
"""Checkpoints kept at quarter ends besides the latest (a whole-run resume goes back to one of them)."""


class JournalError(DhnError, RuntimeError):
    """The journal file is missing, of another run, or damaged."""


@dataclass
class Checkpoint:
    step: int
    day: int
    quarter: int
    state: tuple[str, bytes]      # (JSON document, npz blob) of `snapshot`
    messages: list[tuple[str, bytes]]


def snapshot(logic) -> tuple[str, bytes]:
    """The light state of an AggregatorLogic (everything but the inputs, the transitions and the policy),
    as a dhn.records (JSON document, npz blob) pair."""
    return pack(logic.to_state(), STATE_KIND)


def restore(logic, state: tuple[str, bytes], transitions, model, where: str = "journal"):
    """`logic` (freshly built for the same run) with the light state of `snapshot` and its heavy parts."""
    try:
        logic.load_state(unpack(state[0], state[1], STATE_KIND, where))
    except RecordError as e:
        raise JournalError(str(e)) from None
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise JournalError(f"{where}: aggregator state does not fit this version ({type(e).__name__}: {e})") from None
    ctl = logic.controller
    if transitions is not None:
        ctl.tuples = transitions
    if hasattr(ctl, "model"):
        ctl.model = model
    return logic


def restore_checkpoint(journal: Journal, logic, ck: Checkpoint, where: str):
    """`logic` (freshly built for the run) as it was after checkpoint `ck` of `journal`: its light state, the
    transitions and the policy recorded up to that step."""
    ctl = logic.controller
    names = ctl.tuples.feature_names if hasattr(ctl, "tuples") else None
    return restore(logic, ck.state, journal.transitions(names, ck.step) if names is not None else None,
                   journal.policy(ck.step), where=where)


STATE_KIND = "aggregator-state"
MESSAGES_KIND = "aggregator-messages"


def _vec(b: bytes) -> np.ndarray:
    return np.frombuffer(b, dtype=np.float64).copy()


def _reading(method):
    """A Journal read that turns SQLite's errors on a damaged file into a JournalError naming it."""

    @functools.wraps(method)
    def wrapped(self, *args, **kwargs):
        try:
            return method(self, *args, **kwargs)
        except sqlite3.DatabaseError as e:
            raise JournalError(f"{self.path}: damaged journal ({e})") from None
    return wrapped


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
                CREATE TABLE IF NOT EXISTS policies(day INTEGER PRIMARY KEY, step INTEGER NOT NULL, model TEXT,
                    arrays BLOB);
                CREATE TABLE IF NOT EXISTS checkpoints(step INTEGER PRIMARY KEY, day INTEGER NOT NULL,
                    quarter INTEGER NOT NULL, quarter_end INTEGER NOT NULL, state TEXT NOT NULL,
                    arrays BLOB NOT NULL, messages TEXT NOT NULL);
            """)
            stored = dict(self.db.execute("SELECT key, value FROM meta").fetchall())
        except sqlite3.DatabaseError as e:
            raise JournalError(f"{self.path}: not a journal ({e})") from None
        if mode.lower() != "wal":
            raise JournalError(f"{self.path}: the file system refuses SQLite's WAL mode ({mode})")
        if resume:
            if stored.get("schema") != str(JOURNAL_SCHEMA):
                raise JournalError(f"{self.path}: journal schema {stored.get('schema')!r}, "
                                   f"this version reads {JOURNAL_SCHEMA}")
            if meta is not None:
                try:
                    want = json.loads(stored.get("run", "{}"))
                except ValueError:
                    raise JournalError(f"{self.path}: the journal's run identity is damaged") from None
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

    def commit_step(self, step: int, day: int, quarter: int, quarter_end: bool, state: tuple[str, bytes],
                    messages: list[tuple[str, bytes]], transitions: list[tuple] = (),
                    policy: tuple[int, object] | None = None) -> None:
        """One dispatch step, atomically: its new transitions (x, u, c, power_kw, x_next, day, quarter),
        the policy fitted in it (day, FittedQIteration), the light state after it (`snapshot`) and the
        messages it sends."""
        self._synchronous("FULL" if transitions or policy is not None else "NORMAL")
        msgs, _ = pack([(str(kind), bytes(payload)) for kind, payload in messages], MESSAGES_KIND,
                       inline_max=float("inf"))
        pol = None
        if policy is not None:
            pol = pack(policy_state(policy[1]), POLICY_KIND)
        db = self.db
        db.execute("BEGIN")
        try:
            for x, u, c, p, xn, d, q in transitions:
                db.execute("INSERT INTO transitions(step, day, quarter, x, u, c, power_kw, x_next) "
                           "VALUES (?,?,?,?,?,?,?,?)",
                           (step, int(d), int(q), np.asarray(x, np.float64).tobytes(), float(u), float(c), float(p),
                            np.asarray(xn, np.float64).tobytes()))
            if pol is not None:
                db.execute("INSERT OR REPLACE INTO policies VALUES (?,?,?,?)", (int(policy[0]), step, pol[0], pol[1]))
            db.execute("INSERT OR REPLACE INTO checkpoints VALUES (?,?,?,?,?,?,?)",
                       (step, day, quarter, int(quarter_end), state[0], state[1], msgs))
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
    @_reading
    def latest(self, at_or_before: int | None = None) -> Checkpoint | None:
        """The newest checkpoint (at or before step `at_or_before` if given)."""
        sql = "SELECT step, day, quarter, state, arrays, messages FROM checkpoints"
        args: tuple = ()
        if at_or_before is not None:
            sql += " WHERE step <= ?"
            args = (at_or_before,)
        row = self.db.execute(sql + " ORDER BY step DESC LIMIT 1", args).fetchone()
        if row is None:
            return None
        try:
            msgs = unpack(row[5], None, MESSAGES_KIND, f"{self.path}: checkpoint of step {row[0]}")
            if not (isinstance(msgs, list) and all(isinstance(m, tuple) and len(m) == 2 and isinstance(m[0], str)
                                                   and isinstance(m[1], bytes) for m in msgs)):
                raise RecordError(f"{self.path}: checkpoint of step {row[0]}: malformed messages")
        except RecordError as e:
            raise JournalError(str(e)) from None
        return Checkpoint(row[0], row[1], row[2], (row[3], row[4]), msgs)

    @_reading
    def transitions(self, feature_names, up_to_step: int | None = None):
        """The recorded transitions as aggregator.controllers.Transitions (in the order they were made)."""
        t = Transitions(tuple(feature_names))
        sql = "SELECT x, u, c, power_kw, x_next, day FROM transitions"
        args: tuple = ()
        if up_to_step is not None:
            sql += " WHERE step <= ?"
            args = (up_to_step,)
        k = len(t.feature_names)
        for x, u, c, p, xn, d in self.db.execute(sql + " ORDER BY seq", args):
            if not (isinstance(x, bytes) and isinstance(xn, bytes) and len(x) == len(xn) == 8 * k):
                raise JournalError(f"{self.path}: a transition of day {d} does not hold {k} features")
            try:
                t.add(_vec(x), u, c, p, _vec(xn), d)
            except (TypeError, ValueError) as e:
                raise JournalError(f"{self.path}: a transition of day {d} is damaged ({e})") from None
        return t

    def count_transitions(self) -> int:
        return int(self.db.execute("SELECT COUNT(*) FROM transitions").fetchone()[0])

    @_reading
    def policy(self, up_to_step: int | None = None):
        """The newest policy (fitted at or before step `up_to_step`), or None."""
        sql = "SELECT model, arrays, day FROM policies"
        args: tuple = ()
        if up_to_step is not None:
            sql += " WHERE step <= ?"
            args = (up_to_step,)
        row = self.db.execute(sql + " ORDER BY day DESC LIMIT 1", args).fetchone()
        if row is None or row[0] is None:
            return None
        where = f"{self.path}: policy of day {row[2]}"
        try:
            return policy_from_state(unpack(row[0], row[1], POLICY_KIND, where))
        except RecordError as e:
            raise JournalError(str(e)) from None
        except ValueError as e:
            raise JournalError(f"{where}: {e}") from None

    def truncate_after(self, step: int) -> None:
        """Forget everything recorded after step `step` (a whole-run resume replays from there)."""
        self._synchronous("FULL")
        self.db.execute("BEGIN")
        for table in ("transitions", "policies", "checkpoints"):
            self.db.execute(f"DELETE FROM {table} WHERE step > ?", (step,))
        self.db.execute("COMMIT")

    def close(self) -> None:
        self.db.close()
