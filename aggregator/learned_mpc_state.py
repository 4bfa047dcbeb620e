"""The learned-model MPC's state as plain values and numpy arrays (dhn.records: JSON plus npz, never pickle).

`controller_state` gives what aggregator.learned_mpc.LearnedMpcController.to_state returns, and
`load_controller_state` puts it back, checked, into a controller built with the same arguments (the
swarm's journal records it inside the aggregator's state at every dispatch step, `dhn swarm --resume`).
The tree, schema LMPC_STATE_SCHEMA (its key `lmpc_schema`):

    config          the constructor's arguments (a controller built with others is refused)
    day, last_air_c the current day; the mean air temperature after the last quarter recorded, C
    measurements    every quarter recorded so far, the midnight refit's data: rows (n,) int, air_c, power_kw,
                    outdoor_c, wind_m_s (n,) float, solar_w_m2 (n, 4) float
    measured        this quarter's row and weather as `observe` took them (row, outdoor_c, solar_w_m2 (4,),
                    wind_m_s), or None before the first quarter
    response_model  the fitted model (aggregator.response_model.FilterBankModel, built from config.model_kw):
                    coef (p,), rmse_c, filters (inputs, taus) after the last quarter seen, k, quarter; None
                    before the first fit
    warmup          the warm-up rule's state (aggregator.rule.RuleController.to_state)
    fit_log         the fits, as `fit_log`
    log             the plans, one column each: row, horizon, known (int), setpoint_kw, pred_air_c, air_c
                    (float), has_air_c (bool; air_c is NaN where False: the quarter was not closed)

The latest QuarterInfo is left out: `observe` hands a new one before every `setpoint_kw`. The controller
draws no random numbers. A missing or malformed entry is a one-line LearnedMpcStateError naming its key.
"""
from __future__ import annotations

import itertools
from operator import itemgetter
from typing import TYPE_CHECKING, NoReturn

import numpy as np

from dhn.aggregator.response_model import HARMONICS, FilterBankModel
from dhn.errors import DhnError
from dhn.records import pack

if TYPE_CHECKING:
    from dhn.aggregator.learned_mpc import LearnedMpcController

LMPC_STATE_SCHEMA = 1
"""Version of the state layout above (bumped when it changes; a controller refuses a state of another one)."""
CONFIG_KEYS = ("p_max_kw", "band_c", "warmup_days", "prices_known_from", "forecast_prices", "days_ahead", "drop",
               "model_kw", "u_max_kw", "slack")
"""The controller's attributes set by its constructor (`config`)."""
MEASUREMENT_COLUMNS = {"rows": "rows", "air_c": "air_c", "power_kw": "power_kw", "outdoor_c": "past_outdoor_c",
                       "wind_m_s": "past_wind_m_s", "solar_w_m2": "past_solar_w_m2"}
"""Column of `measurements` -> the controller's list it holds."""
LOG_INT = ("row", "horizon", "known")
LOG_FLOAT = ("setpoint_kw", "pred_air_c")
FACADES = 4


class LearnedMpcStateError(DhnError, ValueError):
    """A learned-model MPC state that is incomplete, damaged or of a controller built otherwise; names the key."""


def _fail(key: str, what: str) -> NoReturn:
    raise LearnedMpcStateError(f"lmpc state: key {key!r} {what}")


def _describe(v) -> str:
    if isinstance(v, np.ndarray):
        return f"an array of dtype {v.dtype} and shape {v.shape}"
    return f"a {type(v).__name__}"


def _item(tree, key: str, where: str = ""):
    """tree[key]; LearnedMpcStateError naming `where.key` if the tree is not a dict or has no such key."""
    path = f"{where}.{key}" if where else key
    if not isinstance(tree, dict):
        if not where:
            raise LearnedMpcStateError(f"lmpc state: must be a mapping, got {_describe(tree)}")
        _fail(where, f"must be a mapping, got {_describe(tree)}")
    if key not in tree:
        _fail(path, "is missing")
    return tree[key]


def _array(tree, key: str, where: str, kinds: str, shape: tuple[int | None, ...]) -> np.ndarray:
    """tree[key] checked to be an array of a dtype kind in `kinds` and shape `shape` (None: any length)."""
    a = _item(tree, key, where)
    ok = isinstance(a, np.ndarray) and a.dtype.kind in kinds and a.ndim == len(shape) and \
        all(s is None or s == n for s, n in zip(shape, a.shape))
    if not ok:
        want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        _fail(f"{where}.{key}" if where else key, f"must be an array of shape {want}, got {_describe(a)}")
    return a


def _scalar(tree, key: str, where: str, kind: type):
    """tree[key] checked to be an int (not a bool) or a float."""
    v = _item(tree, key, where)
    if type(v) is not kind:
        _fail(f"{where}.{key}" if where else key, f"must be a {kind.__name__}, got {_describe(v)}")
    return v


def _same(a, b) -> bool:
    """Equal as recorded values (arrays by content, tuples apart from lists)."""
    inline = float("inf")
    return pack(a, "value", inline_max=inline)[0] == pack(b, "value", inline_max=inline)[0]


def config_of(ctl: LearnedMpcController) -> dict:
    return {k: getattr(ctl, k) for k in CONFIG_KEYS}


def model_state(m: FilterBankModel | None) -> dict | None:
    """A fitted FilterBankModel's fitted attributes and filter state (its constructor's from config.model_kw)."""
    if m is None:
        return None
    return {"coef": m.coef_, "rmse_c": float(m.rmse_c_), "filters": m.filters_, "k": int(m.k_),
            "quarter": int(m.quarter_)}


def model_from_state(st, model_kw: dict) -> FilterBankModel | None:
    """The FilterBankModel of `model_state`, built with `model_kw`."""
    if st is None:
        return None
    m = FilterBankModel(**model_kw)
    where = "response_model"
    taus = m.tau_h.size
    filters = _array(st, "filters", where, "f", (None, taus))
    coef = _array(st, "coef", where, "f", (filters.shape[0] * taus + 2 * HARMONICS + taus + 1,))
    m.coef_, m.filters_ = coef.copy(), filters.copy()
    m.rmse_c_ = _scalar(st, "rmse_c", where, float)
    m.k_ = _scalar(st, "k", where, int)
    m.quarter_ = _scalar(st, "quarter", where, int)
    return m


def _stacked(rows, dtype, n: int, width: int) -> np.ndarray:
    """(n, width) array of n rows of `width` values each (an iterable of sequences; faster than np.array)."""
    return np.fromiter(itertools.chain.from_iterable(rows), dtype, n * width).reshape(n, width)


def log_columns(log: list[dict]) -> dict[str, np.ndarray]:
    """The plans' log as columns (see the module doc)."""
    n = len(log)
    ints = _stacked(map(itemgetter(*LOG_INT), log), np.int64, n, len(LOG_INT))
    floats = _stacked(map(itemgetter(*LOG_FLOAT), log), np.float64, n, len(LOG_FLOAT))
    cols = {k: ints[:, j].copy() for j, k in enumerate(LOG_INT)}
    cols.update({k: floats[:, j].copy() for j, k in enumerate(LOG_FLOAT)})
    cols["air_c"] = np.fromiter((r.get("air_c", np.nan) for r in log), np.float64, n)
    cols["has_air_c"] = np.fromiter(("air_c" in r for r in log), bool, n)
    return cols


def log_from_columns(cols) -> list[dict]:
    """The log of `log_columns`, each entry's keys in the controller's order."""
    n = _array(cols, "row", "log", "iu", (None,)).shape[0]
    ints = [_array(cols, k, "log", "iu", (n,)).tolist() for k in LOG_INT]
    floats = [_array(cols, k, "log", "f", (n,)).tolist() for k in LOG_FLOAT]
    air = _array(cols, "air_c", "log", "f", (n,)).tolist()
    has = _array(cols, "has_air_c", "log", "b", (n,)).tolist()
    out = []
    for i in range(n):
        r = {k: c[i] for k, c in zip(LOG_INT + LOG_FLOAT, ints + floats)}
        if has[i]:
            r["air_c"] = air[i]
        out.append(r)
    return out


def controller_state(ctl: LearnedMpcController) -> dict:
    """Everything the controller's future decisions, logs and stats depend on (see the module doc)."""
    meas = {k: np.asarray(getattr(ctl, attr), dtype=np.int64 if k == "rows" else np.float64)
            for k, attr in MEASUREMENT_COLUMNS.items() if k != "solar_w_m2"}
    meas["solar_w_m2"] = _stacked(ctl.past_solar_w_m2, np.float64, len(ctl.past_solar_w_m2), FACADES)
    m = ctl.measured
    measured = None if m is None else {"row": int(m[0]), "outdoor_c": float(m[1]),
                                       "solar_w_m2": np.asarray(m[2], dtype=np.float64), "wind_m_s": float(m[3])}
    return {"lmpc_schema": LMPC_STATE_SCHEMA, "config": config_of(ctl), "day": int(ctl.day),
            "last_air_c": float(ctl.last_air_c), "measurements": meas, "measured": measured,
            "response_model": model_state(ctl.response_model), "warmup": ctl.warmup.to_state(),
            "fit_log": [dict(f) for f in ctl.fit_log], "log": log_columns(ctl.log)}


def _check_config(ctl: LearnedMpcController, config) -> None:
    for k, v in config_of(ctl).items():
        if not _same(_item(config, k, "config"), v):
            _fail(f"config.{k}", f"is {config[k]!r}, this controller was built with {v!r}")


def _measurements(meas) -> dict[str, list]:
    """The controller's lists of the recorded quarters (attribute -> list)."""
    n = _array(meas, "rows", "measurements", "iu", (None,)).shape[0]
    out = {}
    for k, attr in MEASUREMENT_COLUMNS.items():
        shape = (n, FACADES) if k == "solar_w_m2" else (n,)
        out[attr] = _array(meas, k, "measurements", "iu" if k == "rows" else "f", shape).tolist()
    return out


def _measured(st) -> tuple[int, float, list[float], float] | None:
    if st is None:
        return None
    where = "measured"
    return (_scalar(st, "row", where, int), _scalar(st, "outdoor_c", where, float),
            _array(st, "solar_w_m2", where, "f", (FACADES,)).tolist(), _scalar(st, "wind_m_s", where, float))


def _warmup_state(ctl: LearnedMpcController, st) -> dict:
    """The warm-up rule's state, with exactly the rule's attributes."""
    want = ctl.warmup.to_state()
    for k in want:
        _item(st, k, "warmup")
    unknown = sorted(set(st) - set(want))
    if unknown:
        _fail(f"warmup.{unknown[0]}", "is not an attribute of the warm-up rule")
    _array(st, "on", "warmup", "b", want["on"].shape)
    return st


def load_controller_state(ctl: LearnedMpcController, state) -> None:
    """Put `controller_state` output back into `ctl` (built with the same arguments); everything is checked
    before anything is set, so a refused state leaves `ctl` as it was."""
    schema = _item(state, "lmpc_schema")
    if schema != LMPC_STATE_SCHEMA:
        _fail("lmpc_schema", f"is {schema!r}, this version reads {LMPC_STATE_SCHEMA}")
    _check_config(ctl, _item(state, "config"))
    lists = _measurements(_item(state, "measurements"))
    fit_log = _item(state, "fit_log")
    if not (isinstance(fit_log, list) and all(isinstance(f, dict) for f in fit_log)):
        _fail("fit_log", f"must be a list of mappings, got {_describe(fit_log)}")
    new = {"day": _scalar(state, "day", "", int), "last_air_c": _scalar(state, "last_air_c", "", float),
           "measured": _measured(_item(state, "measured")),
           "response_model": model_from_state(_item(state, "response_model"), ctl.model_kw),
           "fit_log": [dict(f) for f in fit_log], "log": log_from_columns(_item(state, "log")), **lists}
    warmup = _warmup_state(ctl, _item(state, "warmup"))
    ctl.warmup.load_state(warmup)
    for k, v in new.items():
        setattr(ctl, k, v)
    ctl.info = None
