"""Tests of the exogenous-input data layer (plant_sim.data, plant_sim.solar, plant_sim.price_model)."""
from __future__ import annotations

import datetime as dt
import json
import socket
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from dhn.plant_sim import data, price_model, solar
from dhn.plant_sim.data import DataError, InputSeries, load_inputs
from tests.paths import REAL_DATA, load_experiment

needs_real = pytest.mark.skipif(not (REAL_DATA / data.WEATHER_FILE).is_file(),
                                reason=f"reference data not found at {REAL_DATA}")
N_YEAR = 35040
WEATHER_HEADER = ["", "Time", "QsolN", "QsolE", "QsolS", "QsolW", "Te", "Tg"]
PRICE_HEADER = ["datetime_be", "price_BE"]

Rows = list[list[str]]


# --------------------------------------------------------------------------- synthetic files

def _stamps(n: int, start: str = "2014-01-01 00:00:00") -> list[str]:
    t0 = dt.datetime.fromisoformat(start)
    return [(t0 + dt.timedelta(minutes=15 * i)).strftime("%Y-%m-%d %H:%M:%S") for i in range(n)]


def weather_rows(n_days: int = 2) -> Rows:
    """Plausible weather rows in the belgium-2014 format (K, W/m2)."""
    n = n_days * 96
    return [[ts, f"{900.0 * (i + 1)}", "10.5", "20.0", "30.0", "15.0", "278.15", "283.15"]
            for i, ts in enumerate(_stamps(n))]


def price_rows(n_days: int = 2) -> Rows:
    """Plausible price rows (EUR/kWh)."""
    return [[ts, f"{0.03 + 0.001 * (i % 7)}"] for i, ts in enumerate(_stamps(n_days * 96))]


def write(path: Path, header: list[str], rows: Rows) -> Path:
    path.write_text("\n".join(";".join(r) for r in [header] + rows) + "\n", encoding="utf-8")
    return path


def make_dir(tmp_path: Path, weather: Rows | None = None, prices: Rows | None = None,
             weather_header: list[str] = WEATHER_HEADER) -> Path:
    write(tmp_path / data.WEATHER_FILE, weather_header, weather_rows() if weather is None else weather)
    write(tmp_path / data.PRICE_FILE, PRICE_HEADER, price_rows() if prices is None else prices)
    return tmp_path


def assert_located(exc: pytest.ExceptionInfo[DataError], name: str, row: int, column: str,
                   phrase: str = "") -> None:
    """The message starts with the file name and names row and column."""
    msg = str(exc.value)
    assert msg.startswith(name + ":"), msg
    assert f"row {row}," in msg, msg
    assert f"column '{column}'" in msg, msg
    assert phrase.lower() in msg.lower(), msg
    assert "\n" not in msg


def assert_inputs_refused(d: Path, name: str, row: int, column: str, phrase: str) -> None:
    """load_inputs(d) raises a DataError located as assert_located checks."""
    with pytest.raises(DataError) as exc:
        load_inputs(d)
    assert_located(exc, name, row, column, phrase)


def setcell(rows: Rows, j: int, k: int, value: str) -> Rows:
    rows[j][k] = value
    return rows


# --------------------------------------------------------------------------- real data

@needs_real
def test_real_data_loads_with_plausible_ranges() -> None:
    s = load_inputs(REAL_DATA)
    assert s.start == dt.date(2014, 1, 1)
    assert s.outdoor_c.shape == s.ground_c.shape == s.wind_m_s.shape == s.price_eur_mwh.shape == (N_YEAR,)
    assert s.solar_w_m2.shape == (N_YEAR, 4)
    assert s.source.startswith("belgium-2014 data in") and "wind" in s.source
    assert 2.0 < s.outdoor_c[: 31 * 96].mean() < 8.0               # Jan 2014 (file: 3.6 degC)
    assert 9.0 < s.outdoor_c.mean() < 13.0 and s.outdoor_c.min() > -20 and s.outdoor_c.max() < 40
    assert np.allclose(s.ground_c, 10.0)                            # Tg = 283.15 K throughout
    assert s.solar_w_m2.min() >= 0.0 and s.solar_w_m2.max() < 1500
    assert 35.0 < s.price_eur_mwh.mean() < 37.5
    assert s.price_eur_mwh.min() < 0 < s.price_eur_mwh.max() <= 200.0
    assert s.wind_m_s.min() >= 0 and 2.0 < s.wind_m_s.mean() < 6.0
    assert s.row_of(dt.date(2014, 2, 1)) == 31 * 96 and s.days_available(dt.date(2014, 12, 31)) == 1


@needs_real
def test_real_wind_is_try_aligned_by_date_and_hour() -> None:
    real, default = load_inputs(REAL_DATA), load_inputs(None)
    assert np.array_equal(real.wind_m_s, default.wind_m_s)          # both start on Jan 1 of a non-leap year


@needs_real
def test_real_data_is_cached() -> None:
    # the cache, not a wall-clock limit (that failed under load; speed is measured in bench/)
    first = load_inputs(REAL_DATA)
    assert load_inputs(REAL_DATA) is first


# --------------------------------------------------------------------------- embedded default

def test_embedded_default_without_network(monkeypatch: pytest.MonkeyPatch) -> None:
    def no_network(*args: object, **kwargs: object) -> None:
        raise AssertionError("network access attempted")
    monkeypatch.setattr(socket.socket, "connect", no_network)
    monkeypatch.setattr(socket, "create_connection", no_network)
    data._embedded_default.cache_clear()
    t0 = time.perf_counter()
    s = load_inputs(None)
    assert time.perf_counter() - t0 < 1.0
    assert s.source.startswith("embedded default (")
    assert s.start == dt.date(2014, 1, 1) and s.n_days == 365 and s.solar_w_m2.shape == (N_YEAR, 4)
    assert 8.0 < s.outdoor_c.mean() < 12.0 and -25 < s.outdoor_c.min() and s.outdoor_c.max() < 40
    assert s.outdoor_c[: 31 * 96].mean() < s.outdoor_c[181 * 96: 212 * 96].mean()   # Jan < Jul
    assert s.solar_w_m2.min() >= 0 and s.solar_w_m2.max() < 1100
    mean_nesw = s.solar_w_m2.mean(axis=0)
    assert mean_nesw[2] > mean_nesw[0] and mean_nesw[1] > mean_nesw[0] and mean_nesw[3] > mean_nesw[0]
    assert abs(mean_nesw[1] - mean_nesw[3]) < 0.2 * mean_nesw[1]                   # E ~ W
    night = s.solar_w_m2.reshape(365, 96, 4)[:, :16]                                # 00:00-04:00
    assert night.max() == 0.0
    assert s.wind_m_s.min() >= 0 and 2.0 < s.wind_m_s.mean() < 6.0
    assert abs(s.price_eur_mwh.mean() - 36.0) < 0.2 * 36.0
    assert 5.0 < s.price_eur_mwh.std() < 25.0
    assert np.all(s.price_eur_mwh.reshape(-1, 4) == s.price_eur_mwh[::4, None])   # hourly values
    assert 7.0 - 1e-9 <= s.ground_c.min() and s.ground_c.max() <= 13.0 + 1e-9


def test_embedded_default_is_deterministic_and_cached() -> None:
    first = load_inputs(None)
    assert load_inputs(None) is first
    data._embedded_default.cache_clear()
    data._try_quarter_hours.cache_clear()
    again = load_inputs(None)
    for name in ("outdoor_c", "ground_c", "solar_w_m2", "wind_m_s", "price_eur_mwh"):
        assert np.array_equal(getattr(first, name), getattr(again, name)), name


def test_series_arrays_are_read_only() -> None:
    s = load_inputs(None)
    with pytest.raises(ValueError):
        s.outdoor_c[0] = 99.0
    with pytest.raises(AttributeError):
        s.start = dt.date(2015, 1, 1)  # type: ignore[misc]


def test_row_of_and_days_available() -> None:
    s = load_inputs(None)
    assert s.row_of(dt.date(2014, 1, 1)) == 0
    assert s.row_of(dt.datetime(2014, 1, 3, 12, 0)) == 2 * 96
    assert s.days_available(dt.date(2014, 1, 1)) == 365
    assert s.days_available(dt.date(2014, 12, 30)) == 2
    assert s.days_available(dt.date(2015, 1, 1)) == 0 and s.days_available(dt.date(2013, 12, 31)) == 0
    for day in (dt.date(2013, 12, 31), dt.date(2015, 1, 1)):
        with pytest.raises(DataError, match="outside"):
            s.row_of(day)


def test_input_series_rejects_bad_shapes() -> None:
    z = np.zeros(96)
    with pytest.raises(ValueError):
        InputSeries(dt.date(2014, 1, 1), z, z, np.zeros((96, 3)), z, z, "x")
    with pytest.raises(ValueError):
        InputSeries(dt.date(2014, 1, 1), z[:95], z[:95], np.zeros((95, 4)), z[:95], z[:95], "x")


# --------------------------------------------------------------------------- models

def test_ground_model_minimum_on_1_march() -> None:
    t = np.arange(0, 365, 0.25)
    g = data.ground_temperature_c(t)
    assert abs(g.mean() - 10.0) < 1e-6 and abs(g.min() - 7.0) < 1e-3 and abs(g.max() - 13.0) < 1e-3
    assert abs(t[g.argmin()] - 59.0) < 0.5


def test_sun_position_and_facades() -> None:
    # solar noon near the March equinox: zenith ~ latitude, sun due south
    hours = np.linspace(11.0, 14.0, 3001)
    cz, az = solar.sun_position(np.full_like(hours, 80.0), hours)
    k = int(cz.argmax())
    assert abs(np.degrees(np.arccos(cz[k])) - 51.4) < 1.0 and abs(az[k] - 180.0) < 1.0
    assert 12.2 < hours[k] < 12.9                      # 12:32 CET minus equation of time
    cz6, az6 = solar.sun_position(np.array([172.0]), np.array([6.0]))     # June morning: NE/E sky
    assert cz6[0] > 0 and 60 < az6[0] < 100
    f = solar.facade_irradiance(np.array([500.0]), np.array([100.0]), cz[k:k + 1], az[k:k + 1])
    n, e, s, w = f[0]
    assert n == pytest.approx(0.5 * 100 + 0.1 * 600)   # sky D/2 + ground-reflected 0.2*(B+D)/2
    assert s > e and abs(e - w) < 3.0 and s == pytest.approx(110 + 500 * np.tan(np.arccos(cz[k])), rel=1e-4)
    low = solar.facade_irradiance(np.array([50.0]), np.array([20.0]), np.array([0.01]), np.array([90.0]))
    assert np.all(np.isfinite(low)) and low.max() < 1100 + 50          # cos(zenith) guard
    below = solar.facade_irradiance(np.array([5.0]), np.array([5.0]), np.array([-0.1]), np.array([90.0]))
    assert np.allclose(below, 0.5 * 10 + 0.1 * 10)                       # sun down: beam -> diffuse


def test_price_model_json_round_trip_and_fit_recovers_levels() -> None:
    model = data.default_price_model()
    again = price_model.from_dict(json.loads(json.dumps(price_model.to_dict(model))))
    assert np.array_equal(model.shape, again.shape) and model.hourly_dof == again.hourly_dof
    assert np.allclose(model.shape.sum(axis=2), 0.0, atol=1e-2)                    # zero-mean shapes
    years = [price_model.generate(model, dt.date(2014, 1, 1), 3 * 365, seed) for seed in range(2)]
    refit = price_model.fit(years[0].reshape(-1, 24), dt.date(2014, 1, 1))
    assert np.abs(refit.level - model.level).max() < 2.5
    assert abs(refit.daily_phi - model.daily_phi) < 0.1
    assert abs(refit.hourly_phi - model.hourly_phi) < 0.1
    assert not np.array_equal(years[0], years[1])


def test_belgian_holidays_2014() -> None:
    h = price_model.belgian_holidays(2014)
    assert price_model.easter_sunday(2014) == dt.date(2014, 4, 20)
    assert {dt.date(2014, 4, 21), dt.date(2014, 5, 29), dt.date(2014, 6, 9), dt.date(2014, 7, 21)} <= h
    assert len(h) == 10 and price_model.day_type(dt.date(2014, 11, 11)) == 1
    assert price_model.day_type(dt.date(2014, 11, 12)) == 0


@needs_real
def test_stored_price_model_is_what_the_fit_script_writes(tmp_path: Path) -> None:
    fit_price_model = load_experiment("fit_price_model")
    out = tmp_path / "pm.json"
    fit_price_model.main([str(REAL_DATA / data.PRICE_FILE), "--out", str(out)])
    stored = json.loads(price_model.default_json_text())
    assert json.loads(out.read_text()) == stored


# --------------------------------------------------------------------------- good synthetic files

def test_synthetic_dir_loads_and_converts_units(tmp_path: Path) -> None:
    w = weather_rows()
    setcell(w, 5, 2, "-0.5")                       # tiny negative irradiance: clipped
    s = load_inputs(make_dir(tmp_path, weather=w))
    assert s.n_days == 2 and s.start == dt.date(2014, 1, 1)
    assert np.allclose(s.outdoor_c, 5.0) and np.allclose(s.ground_c, 10.0)
    assert s.solar_w_m2[5, 0] == 0.0 and s.solar_w_m2[6, 0] == 10.5
    assert np.allclose(s.solar_w_m2[:, 2], 30.0)
    assert np.allclose(s.price_eur_mwh[:7], [30, 31, 32, 33, 34, 35, 36])
    assert s.wind_m_s.shape == (192,)


def test_missing_wind_source_aligns_leap_day(tmp_path: Path) -> None:
    start = "2016-02-28 00:00:00"
    w = [[ts] + r[1:] for ts, r in zip(_stamps(3 * 96, start), weather_rows(3))]
    p = [[ts, r[1]] for ts, r in zip(_stamps(3 * 96, start), price_rows(3))]
    s = load_inputs(make_dir(tmp_path, weather=w, prices=p))
    default = load_inputs(None)
    feb28 = default.row_of(dt.date(2014, 2, 28))
    mar1 = default.row_of(dt.date(2014, 3, 1))
    assert np.array_equal(s.wind_m_s[96:192], default.wind_m_s[feb28:feb28 + 96])   # Feb 29 -> Feb 28
    assert np.array_equal(s.wind_m_s[192:], default.wind_m_s[mar1:mar1 + 96])


# --------------------------------------------------------------------------- bad data

W, P = data.WEATHER_FILE, data.PRICE_FILE
Mut = Callable[[Rows], Rows]

WEATHER_CASES: list[tuple[str, Mut, int, str, str]] = [
    ("non-numeric", lambda r: setcell(r, 10, 6, "warm"), 12, "Te", "non-numeric"),
    ("empty cell", lambda r: setcell(r, 3, 3, ""), 5, "QsolE", "non-numeric"),
    ("nan", lambda r: setcell(r, 1232, 6, "nan") if len(r) > 1232 else setcell(r, 100, 6, "NaN"),
     102, "Te", "NaN"),
    ("inf", lambda r: setcell(r, 7, 7, "inf"), 9, "Tg", "infinite"),
    ("celsius given", lambda r: setcell(r, 20, 6, "5.0"), 22, "Te", "Kelvin"),
    ("ground celsius", lambda r: setcell(r, 0, 7, "10.0"), 2, "Tg", "Kelvin"),
    ("absurd kelvin", lambda r: setcell(r, 4, 6, "180.0"), 6, "Te", "implausible"),
    ("negative irradiance", lambda r: setcell(r, 30, 4, "-3.0"), 32, "QsolS", "negative"),
    ("huge irradiance", lambda r: setcell(r, 31, 5, "2500"), 33, "QsolW", "irradiance"),
    ("gap", lambda r: r[:50] + r[51:], 52, "timestamp", "gap"),
    ("non-monotonic", lambda r: r[:40] + [r[41], r[40]] + r[42:], 43, "timestamp", "non-monotonic"),
    ("duplicate", lambda r: r[:40] + [r[40], r[40]] + r[42:], 43, "timestamp", "non-monotonic"),
    ("bad timestamp", lambda r: setcell(r, 60, 0, "2014-01-01 25:00:00"), 62, "timestamp", "timestamp"),
    ("not midnight", lambda r: r[1:] + [r[0]], 2, "timestamp", "midnight"),
    ("partial day", lambda r: r[:-1], 193, "timestamp", "whole number of days"),
    ("no data rows", lambda r: [], 2, "timestamp", "no data rows"),
    ("short row", lambda r: r[:9] + [r[9][:5]] + r[10:], 11, "QsolW", "fields"),
    ("Time column", lambda r: setcell(r, 70, 1, "12345.0"), 72, "Time", "900 s"),
    ("blank line", lambda r: r[:15] + [[""]] + r[15:], 17, "timestamp", "empty line"),
]


@pytest.mark.parametrize("label,mutate,row,column,phrase", WEATHER_CASES, ids=[c[0] for c in WEATHER_CASES])
def test_bad_weather_file(tmp_path: Path, label: str, mutate: Mut, row: int, column: str, phrase: str) -> None:
    assert_inputs_refused(make_dir(tmp_path, weather=mutate(weather_rows())), W, row, column, phrase)


PRICE_CASES: list[tuple[str, Mut, int, str, str]] = [
    ("non-numeric", lambda r: setcell(r, 99, 1, "0,035"), 101, "price_BE", "non-numeric"),
    ("nan", lambda r: setcell(r, 8, 1, "NaN"), 10, "price_BE", "NaN"),
    ("absurd price", lambda r: setcell(r, 12, 1, "35.2"), 14, "price_BE", "absurd"),
    ("absurd negative", lambda r: setcell(r, 13, 1, "-6"), 15, "price_BE", "absurd"),
    ("length mismatch", lambda r: r[:96], 98, "datetime_be", "length mismatch"),
    ("gap", lambda r: r[:3] + r[4:], 5, "datetime_be", "gap"),
    ("non-monotonic", lambda r: r[:100] + [r[101], r[100]] + r[102:], 103, "datetime_be", "non-monotonic"),
    ("start mismatch", lambda r: [[ts, v] for ts, (_, v) in zip(_stamps(192, "2014-01-02 00:00:00"), r)],
     2, "datetime_be", "starts 2014-01-02"),
]


@pytest.mark.parametrize("label,mutate,row,column,phrase", PRICE_CASES, ids=[c[0] for c in PRICE_CASES])
def test_bad_price_file(tmp_path: Path, label: str, mutate: Mut, row: int, column: str, phrase: str) -> None:
    assert_inputs_refused(make_dir(tmp_path, prices=mutate(price_rows())), P, row, column, phrase)


def test_longer_prices_than_weather(tmp_path: Path) -> None:
    assert_inputs_refused(make_dir(tmp_path, weather=weather_rows(1), prices=price_rows(2)), P, 98, "datetime_be",
                          "length mismatch")


@pytest.mark.parametrize("missing", [W, P])
def test_missing_file(tmp_path: Path, missing: str) -> None:
    d = make_dir(tmp_path)
    (d / missing).unlink()
    with pytest.raises(DataError) as exc:
        load_inputs(d)
    assert str(exc.value).startswith(missing + ": file not found")


def test_missing_column(tmp_path: Path) -> None:
    header = [h if h != "Te" else "T_e" for h in WEATHER_HEADER]
    with pytest.raises(DataError) as exc:
        load_inputs(make_dir(tmp_path, weather_header=header))
    assert_located(exc, W, 1, "Te", "missing column")
    write(tmp_path / P, ["datetime_be", "price"], price_rows())
    with pytest.raises(DataError) as exc:
        data.read_price_csv(tmp_path / P)
    assert_located(exc, P, 1, "price_BE", "missing column")


def test_edit_is_seen_after_cache(tmp_path: Path) -> None:
    d = make_dir(tmp_path)
    assert load_inputs(d).n_days == 2
    write(d / W, WEATHER_HEADER, setcell(weather_rows(), 3, 6, "oops"))
    with pytest.raises(DataError):
        load_inputs(d)


# --------------------------------------------------------------------------- TRY file

def _try_copy(tmp_path: Path, line_no: int, field: int, value: str) -> Path:
    """Copy of demandlib's TRY file with one whitespace field of line ``line_no`` replaced."""
    lines = data.try_path().read_text(encoding="latin-1").splitlines()
    cells = lines[line_no - 1].split()
    cells[field] = value
    lines[line_no - 1] = "  ".join(cells)
    out = tmp_path / data.TRY_FILE
    out.write_text("\n".join(lines) + "\n", encoding="latin-1")
    return out


def test_try_file_parses() -> None:
    y = data.read_try(data.try_path())
    assert y.temp_c.size == 8760 and 8.0 < y.temp_c.mean() < 12.0
    assert y.hour[0] == 1 and y.hour[-1] == 24 and y.month[-1] == 12 and y.day[-1] == 31
    assert y.beam_w_m2.min() >= 0 and y.diffuse_w_m2.min() >= 0 and y.wind_m_s.min() >= 0


@pytest.mark.parametrize("field,value,column,phrase", [
    (8, "275.3", "t", "Kelvin"),          # Kelvin where degC is expected
    (8, "x", "t", "non-numeric"),
    (7, "-2.0", "WG", "wind"),
    (13, "-5", "B", "negative"),
    (4, "7", "HH", "calendar order"),
])
def test_bad_try_file(tmp_path: Path, field: int, value: str, column: str, phrase: str) -> None:
    path = _try_copy(tmp_path, 100, field, value)
    with pytest.raises(DataError) as exc:
        data.read_try(path)
    assert_located(exc, data.TRY_FILE, 100, column, phrase)


# --------------------------------------------------------------------------- static tables

PIPE_HEADER = ["DN", "Dc", "Di", "Do", "Dcc", "s", "Rs", "Rel roughness", "Friction factor", "Max mflow", "vmax"]


def pipe_rows() -> Rows:
    return [["20", "0.125", "0.0217", "0.0269", "0.019", "0.0026", "12.259", "0.0046", "0.0296", "0.179", "0.484"],
            ["25", "0.14", "0.0273", "0.0337", "0.019", "0.0032", "11.321", "0.0037", "0.0277", "0.329", "0.562"]]


def test_pipe_catalog_synthetic_and_errors(tmp_path: Path) -> None:
    cat = data.load_pipe_catalog(write(tmp_path / "pipes.csv", PIPE_HEADER, pipe_rows()))
    assert cat.dn.tolist() == [20, 25] and cat.dn.dtype.kind == "i" and len(cat) == 2
    assert cat.inner_diameter_m[1] == 0.0273 and cat.rs_k_m_per_w[0] == 12.259 and cat.index_of(25) == 1
    assert cat.max_flow_kg_s[0] == 0.179 and cat.vmax_m_s[1] == 0.562 and cat.friction_factor[0] == 0.0296
    bad = [(lambda r: setcell(r, 1, 6, "abc"), 3, "Rs", "non-numeric"),
           (lambda r: setcell(r, 0, 2, "-0.1"), 2, "Di", "> 0"),
           (lambda r: setcell(r, 1, 0, "20"), 3, "DN", "ascending"),
           (lambda r: setcell(r, 1, 0, "25.5"), 3, "DN", "integer")]
    for mutate, row, column, phrase in bad:
        path = write(tmp_path / "pipes.csv", PIPE_HEADER, mutate(pipe_rows()))
        with pytest.raises(DataError) as exc:
            data.load_pipe_catalog(path)
        assert_located(exc, "pipes.csv", row, column, phrase)
    path = write(tmp_path / "pipes.csv", [h for h in PIPE_HEADER if h != "vmax"], [r[:-1] for r in pipe_rows()])
    with pytest.raises(DataError) as exc:
        data.load_pipe_catalog(path)
    assert_located(exc, "pipes.csv", 1, "vmax", "missing column")


def test_building_params_synthetic_and_errors(tmp_path: Path) -> None:
    header = ["param", "SFH_A", "SFH_B"]
    rows = [["CiD", "1.0e6", "2e6"], ["UwD", "120.5", "99"]]
    p = data.load_building_params(write(tmp_path / "b.csv", header, rows))
    assert p == {"SFH_A": {"CiD": 1e6, "UwD": 120.5}, "SFH_B": {"CiD": 2e6, "UwD": 99.0}}
    with pytest.raises(DataError) as exc:
        data.load_building_params(write(tmp_path / "b.csv", header, [rows[0], ["UwD", "1", "inf"]]))
    assert_located(exc, "b.csv", 3, "SFH_B", "infinite")
    with pytest.raises(DataError) as exc:
        data.load_building_params(write(tmp_path / "b.csv", header, [rows[0], rows[0]]))
    assert_located(exc, "b.csv", 3, "param", "duplicate")
    with pytest.raises(DataError) as exc:
        data.load_building_params(write(tmp_path / "b.csv", ["name"] + header[1:], rows))
    assert_located(exc, "b.csv", 1, "param", "missing column")


@needs_real
def test_real_static_tables() -> None:
    cat = data.load_pipe_catalog(REAL_DATA / "pipe_catalog_twin.csv")
    assert len(cat) == 22 and cat.dn[0] == 20 and cat.dn[-1] == 1000
    assert np.all(np.diff(cat.inner_diameter_m) > 0) and cat.rs_k_m_per_w[0] == pytest.approx(12.259)
    b = data.load_building_params(REAL_DATA / "building_rc_params.csv")
    assert len(b) == 42 and all(len(v) == 67 for v in b.values())
    assert b["SFH_D_4_2zone_REF2"]["CiD"] > 0
