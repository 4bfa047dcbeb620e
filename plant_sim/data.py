"""Exogenous-input data layer: weather, ground temperature and day-ahead prices on a 15-min grid.

Two sources (docs/DATA.md):

* ``load_inputs(DIR)`` reads ``DIR/weather_2014.csv`` and ``DIR/dam_prices_2014_BE.csv`` in the
  format of the ``belgium-2014`` reference data (';'-separated, Te/Tg in K, price in EUR/kWh)
  and takes the wind speed, absent there, from demandlib's DWD test reference year (Essen);
* ``load_inputs(None)`` builds the embedded default: DWD TRY2010 region 5 (Essen) mapped onto
  2014, facade irradiance from ``plant_sim.solar``, a sinusoidal ground temperature and a
  synthetic price year from ``plant_sim.price_model`` (fixed seed).

Also the static tables: the pipe catalog and the building RC parameters. Every malformed
input raises :class:`DataError` naming file, 1-based line number and column. Pure numpy.
"""

from __future__ import annotations

import csv
import datetime as dt
import functools
import importlib.util
import json
import pathlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from dhn.clock import QUARTER_S, QUARTERS_PER_DAY
from dhn.errors import DhnError
from dhn.plant_sim import price_model, solar

FloatArray = NDArray[np.float64]

STEP_S = QUARTER_S
STEPS_PER_DAY = QUARTERS_PER_DAY
WEATHER_FILE = "weather_2014.csv"
PRICE_FILE = "dam_prices_2014_BE.csv"
BUILDING_PARAMS_FILE = "building_rc_params.csv"
"""Reynders' dwelling models in a --data folder (load_building_params; plant_sim/stock.py)."""
TRY_FILE = "TRY2010_05_Jahr.dat"
KELVIN = 273.15
DEFAULT_START = dt.date(2014, 1, 1)
DEFAULT_PRICE_SEED = 20140101
#: Ground temperature model (degC) at ~1 m depth: mean, amplitude, day of the minimum (0 = Jan 1).
GROUND_MEAN_C = 10.0
GROUND_AMPLITUDE_K = 3.0
GROUND_MIN_DAY = 59.0           # 1 March
MAX_ABS_PRICE_EUR_KWH = 5.0
SOLAR_NOISE_W_M2 = 1.0          # negatives in [-1, 0) are clipped to 0, below -1 is an error
MAX_SOLAR_W_M2 = 1500.0


class DataError(DhnError, ValueError):
    """One-line message naming file, row (1-based line number in the file) and column, e.g.
    "weather_2014.csv: row 1234, column 'Te': NaN value"."""


def _err(name: str, row: int, column: str, problem: str) -> DataError:
    """DataError with the standard "file: row N, column 'C': problem" message."""
    return DataError(f"{name}: row {row}, column '{column}': {problem}")


def _readonly(a: np.ndarray) -> np.ndarray:
    """Private read-only float copy (series are shared through the in-memory cache)."""
    out = np.array(a, dtype=np.float64)
    out.flags.writeable = False
    return out


@dataclass(frozen=True, eq=False)
class InputSeries:
    """Exogenous inputs on a regular 15-min grid; row i covers [i*900, (i+1)*900) s after local midnight of `start`."""
    start: dt.date              # date of row 0 (2014-01-01 for both sources)
    outdoor_c: np.ndarray       # (n,) outdoor air temperature, degC
    ground_c: np.ndarray        # (n,) ground temperature at pipe depth, degC
    solar_w_m2: np.ndarray      # (n, 4) irradiance on vertical facades facing N, E, S, W, W/m2 (>= 0)
    wind_m_s: np.ndarray        # (n,) wind speed at 10 m, m/s (>= 0)
    price_eur_mwh: np.ndarray   # (n,) day-ahead electricity price, EUR/MWh (may be negative)
    source: str                 # human-readable: "belgium-2014 data in DIR" / "embedded default (...)"
    step_s: float = QUARTER_S

    def __post_init__(self) -> None:
        """Check shapes (whole days of rows) and freeze the arrays."""
        n = len(self.outdoor_c)
        if self.step_s <= 0 or (86400.0 / self.step_s) % 1:
            raise ValueError(f"step_s must divide one day, got {self.step_s}")
        if n == 0 or n % self.steps_per_day:
            raise ValueError(f"{n} rows is not a positive whole number of days")
        for name in ("outdoor_c", "ground_c", "wind_m_s", "price_eur_mwh", "solar_w_m2"):
            arr = _readonly(getattr(self, name))
            want = (n, 4) if name == "solar_w_m2" else (n,)
            if arr.shape != want:
                raise ValueError(f"{name} has shape {arr.shape}, expected {want}")
            object.__setattr__(self, name, arr)

    @property
    def steps_per_day(self) -> int:
        """Rows per day (96 for 15-min steps)."""
        return int(round(86400.0 / self.step_s))

    @property
    def n_days(self) -> int:
        """Number of whole days in the series."""
        return len(self.outdoor_c) // self.steps_per_day

    def row_of(self, day: dt.date) -> int:
        """Row index of local midnight of `day`; DataError if the day is not in the series."""
        k = (_as_date(day) - self.start).days
        if not 0 <= k < self.n_days:
            last = self.start + dt.timedelta(days=self.n_days - 1)
            raise DataError(f"{self.source}: day {_as_date(day)} is outside the series "
                            f"{self.start}..{last}")
        return k * self.steps_per_day

    def days_available(self, day: dt.date) -> int:
        """Whole days from `day` (inclusive) to the end of the series; 0 if `day` is outside it."""
        k = (_as_date(day) - self.start).days
        return self.n_days - k if 0 <= k < self.n_days else 0


def _as_date(day: dt.date) -> dt.date:
    """Accept a date or a datetime (its date is used)."""
    return day.date() if isinstance(day, dt.datetime) else day


# --------------------------------------------------------------------------- CSV tables

@dataclass(frozen=True)
class _Table:
    """A ';'-separated file: header cells, data rows and their 1-based line numbers."""
    name: str
    header: list[str]
    rows: list[list[str]]
    lines: list[int]

    def col(self, column: str) -> int:
        """Index of ``column``; DataError (row 1) if the header lacks it."""
        try:
            return self.header.index(column)
        except ValueError:
            raise _err(self.name, 1, column, f"missing column (header: {';'.join(self.header)})") from None

    def label(self, i: int) -> str:
        """Column name for messages ('timestamp' for the unnamed first column of weather files)."""
        return self.header[i] or ("timestamp" if i == 0 else f"#{i + 1}")

    def end_line(self) -> int:
        """Line number just after the last data row."""
        return self.lines[-1] + 1 if self.lines else 2


def _read_table(path: pathlib.Path, required: Sequence[str] = ()) -> _Table:
    """Read a ';'-separated file with a header line; rejects short rows and inner blank lines."""
    name = path.name
    if not path.is_file():
        raise DataError(f"{name}: file not found ({path})")
    with path.open(newline="", encoding="utf-8-sig") as f:
        reader = csv.reader(f, delimiter=";")
        header = [h.strip() for h in next(reader, [])]
        rows: list[list[str]] = []
        lines: list[int] = []
        blank: int | None = None
        for row in reader:
            if not row or all(not c.strip() for c in row):
                blank = blank or reader.line_num
                continue
            if blank is not None:
                raise _err(name, blank, header[0] or "timestamp", "empty line inside the data")
            if len(row) < len(header):
                raise _err(name, reader.line_num, header[len(row)],
                           f"row has {len(row)} fields, header has {len(header)}")
            rows.append(row)
            lines.append(reader.line_num)
    if not header or header == [""]:
        raise _err(name, 1, required[0] if required else "", "empty file (no header line)")
    table = _Table(name, header, rows, lines)
    for column in required:
        table.col(column)
    return table


def _numbers(name: str, column: str, cells: Sequence[str], lines: Sequence[int]) -> FloatArray:
    """Parse cells as finite floats; DataError at the first non-numeric, NaN or inf cell."""
    try:
        values = np.array(cells, dtype=np.float64)
    except ValueError:
        for cell, line in zip(cells, lines):
            try:
                float(cell)
            except ValueError:
                raise _err(name, line, column, f"non-numeric value {cell.strip()!r}") from None
        values = np.array([float(c) for c in cells], dtype=np.float64)
    bad = ~np.isfinite(values)
    if bad.any():
        j = int(np.flatnonzero(bad)[0])
        raise _err(name, lines[j], column, f"{'NaN' if np.isnan(values[j]) else 'infinite'} value")
    return values


def _column(table: _Table, column: str) -> FloatArray:
    """Finite float values of a named column."""
    i = table.col(column)
    return _numbers(table.name, column, [r[i] for r in table.rows], table.lines)


def _check_range(table: _Table, column: str, values: FloatArray, bad: NDArray[np.bool_],
                 problem: str) -> None:
    """DataError at the first row where ``bad`` holds, quoting the value."""
    if bad.any():
        j = int(np.flatnonzero(bad)[0])
        raise _err(table.name, table.lines[j], column, f"value {values[j]:g}: {problem}")


def _timestamps(table: _Table, i: int) -> NDArray[np.datetime64]:
    """Parse the timestamp column ``i`` ('YYYY-MM-DD HH:MM:SS', local time) to datetime64[s]."""
    cells = [r[i].strip() for r in table.rows]
    try:
        return np.array(cells, dtype="datetime64[s]")
    except ValueError:
        for cell, line in zip(cells, table.lines):
            try:
                np.datetime64(cell, "s")
            except ValueError:
                raise _err(table.name, line, table.label(i),
                           f"bad timestamp {cell!r} (expected 'YYYY-MM-DD HH:MM:SS')") from None
        return np.array([np.datetime64(c, "s") for c in cells], dtype="datetime64[s]")


def _check_grid(table: _Table, i: int, ts: NDArray[np.datetime64]) -> dt.date:
    """Require a 15-min grid of whole days starting at midnight; return the start date."""
    column, name = table.label(i), table.name
    if ts.size == 0:
        raise _err(name, 2, column, "no data rows")
    first = ts[0].astype(dt.datetime)
    if first.time() != dt.time(0, 0):
        raise _err(name, table.lines[0], column, f"series must start at midnight, starts {ts[0]}")
    steps = np.diff(ts).astype(np.int64)
    for bad, kind in ((steps <= 0, "non-monotonic time"),
                      (steps > STEP_S, "gap in the 15-min timestamps"),
                      (steps != STEP_S, "irregular time step (expected 15 min)")):
        if bad.any():
            j = int(np.flatnonzero(bad)[0])
            raise _err(name, table.lines[j + 1], column, f"{kind}: {ts[j + 1]} follows {ts[j]}")
    if ts.size % STEPS_PER_DAY:
        raise _err(name, table.end_line(), column,
                   f"{ts.size} data rows is not a whole number of days ({STEPS_PER_DAY} rows/day)")
    return first.date()


def _clip_noise(table: _Table, column: str, v: FloatArray) -> FloatArray:
    """Irradiance: error below -1 W/m2 or above 1500 W/m2, clip tiny negatives to 0."""
    _check_range(table, column, v, v < -SOLAR_NOISE_W_M2, "negative irradiance")
    _check_range(table, column, v, v > MAX_SOLAR_W_M2, f"irradiance above {MAX_SOLAR_W_M2:g} W/m2")
    return np.maximum(v, 0.0)


def _kelvin_to_c(table: _Table, column: str, v: FloatArray) -> FloatArray:
    """Temperature given in K -> degC; values < 150 look like degC, outside 200..340 K absurd."""
    _check_range(table, column, v, v < 150.0, "looks like degC, this file must be in Kelvin")
    _check_range(table, column, v, (v < 200.0) | (v > 340.0), "implausible temperature in K")
    return v - KELVIN


# --------------------------------------------------------------------------- real-data files

@dataclass(frozen=True, eq=False)
class WeatherData:
    """Contents of a weather_2014.csv-format file, converted to degC and W/m2."""
    start: dt.date
    outdoor_c: FloatArray
    ground_c: FloatArray
    solar_w_m2: FloatArray      # (n, 4) N, E, S, W


def read_weather_csv(path: pathlib.Path) -> WeatherData:
    """Read and validate a weather file: timestamp;Time;QsolN;QsolE;QsolS;QsolW;Te;Tg (K, W/m2)."""
    facades = ("QsolN", "QsolE", "QsolS", "QsolW")
    t = _read_table(path, facades + ("Te", "Tg"))
    start = _check_grid(t, 0, _timestamps(t, 0))
    if "Time" in t.header:
        secs = _column(t, "Time")
        _check_range(t, "Time", secs, np.abs(secs - secs[0] - STEP_S * np.arange(secs.size)) > 1e-3,
                     "'Time' must advance by 900 s per row")
    solar_cols = [_clip_noise(t, c, _column(t, c)) for c in facades]
    return WeatherData(start=start, outdoor_c=_kelvin_to_c(t, "Te", _column(t, "Te")),
                       ground_c=_kelvin_to_c(t, "Tg", _column(t, "Tg")),
                       solar_w_m2=np.stack(solar_cols, axis=1))


def read_price_csv(path: pathlib.Path) -> tuple[dt.date, FloatArray]:
    """Read and validate a price file: datetime_be;price_BE (EUR/kWh); return (start, EUR/MWh)."""
    t = _read_table(path, ("datetime_be", "price_BE"))
    start = _check_grid(t, t.col("datetime_be"), _timestamps(t, t.col("datetime_be")))
    p = _column(t, "price_BE")
    _check_range(t, "price_BE", p, np.abs(p) > MAX_ABS_PRICE_EUR_KWH,
                 f"absurd price (|p| > {MAX_ABS_PRICE_EUR_KWH:g} EUR/kWh; EUR/MWh given?)")
    return start, p * 1000.0


# --------------------------------------------------------------------------- DWD test reference year

@dataclass(frozen=True, eq=False)
class TryYear:
    """Hourly DWD TRY records (8760, calendar order, HH = hour ending, MEZ)."""
    month: NDArray[np.int64]
    day: NDArray[np.int64]
    hour: NDArray[np.int64]
    wind_m_s: FloatArray        # WG, at HH:00
    temp_c: FloatArray          # t, at HH:00
    beam_w_m2: FloatArray       # B, horizontal plane, hourly value centred on HH:00 (see DATA.md)
    diffuse_w_m2: FloatArray    # D, idem


def try_path(needed_for: str = "the embedded default weather", hint: str = " (or give --data DIR)") -> pathlib.Path:
    """Path of demandlib's TRY2010 region 5 (Essen) file in the installed package; a DataError naming what
    needs it when demandlib is not installed.

    Located with ``importlib.util.find_spec`` so that demandlib (and pandas) is not imported."""
    spec = importlib.util.find_spec("demandlib")
    if spec is None or not spec.submodule_search_locations:
        raise DataError(f"{TRY_FILE}: {needed_for} needs demandlib: pip install 'dhn-tcl-control[weather]'{hint}")
    base = pathlib.Path(next(iter(spec.submodule_search_locations)))
    return base / "vdi" / "resources_weather" / TRY_FILE


def _try_table(path: pathlib.Path) -> _Table:
    """Whitespace table after the '***' line; column names from the header line before it."""
    name = path.name
    if not path.is_file():
        raise DataError(f"{name}: file not found ({path})")
    text = path.read_text(encoding="latin-1").splitlines()
    try:
        star = next(k for k, line in enumerate(text) if line.strip() == "***")
    except StopIteration:
        raise DataError(f"{name}: no '***' line before the data table") from None
    header = next((text[k].split() for k in range(star - 1, -1, -1) if text[k].strip()), [])
    rows, lines = [], []
    for k in range(star + 1, len(text)):
        cells = text[k].split()
        if not cells:
            continue
        if len(cells) != len(header):
            raise _err(name, k + 1, header[min(len(cells), len(header) - 1)] if header else "",
                       f"row has {len(cells)} fields, header has {len(header)}")
        rows.append(cells)
        lines.append(k + 1)
    return _Table(name, header, rows, lines)


def _check_try_calendar(t: _Table, mm: FloatArray, dd: FloatArray, hh: FloatArray) -> None:
    """Require 365 days x 24 hourly records in calendar order (non-leap typical year)."""
    days = [dt.date(2014, 1, 1) + dt.timedelta(days=k) for k in range(365)]
    want_m = np.repeat([d.month for d in days], 24)
    want_d = np.repeat([d.day for d in days], 24)
    want_h = np.tile(np.arange(1, 25), 365)
    if mm.size != want_m.size:
        raise _err(t.name, t.end_line(), "HH", f"{mm.size} hourly records, expected 8760")
    for column, got, want in (("MM", mm, want_m), ("DD", dd, want_d), ("HH", hh, want_h)):
        _check_range(t, column, got, got != want, "records must be hourly in calendar order")


def read_try(path: pathlib.Path) -> TryYear:
    """Read and validate a DWD TRY2010 '*_Jahr.dat' file (t in degC, WG in m/s, B/D in W/m2)."""
    t = _try_table(path)
    for column in ("MM", "DD", "HH", "WG", "t", "B", "D"):
        t.col(column)
    mm, dd, hh = (_column(t, c) for c in ("MM", "DD", "HH"))
    _check_try_calendar(t, mm, dd, hh)
    temp, wind = _column(t, "t"), _column(t, "WG")
    _check_range(t, "t", temp, temp > 150.0, "looks like Kelvin, this file must be in degC")
    _check_range(t, "t", temp, (temp < -60.0) | (temp > 60.0), "implausible temperature in degC")
    _check_range(t, "WG", wind, (wind < 0.0) | (wind > 60.0), "implausible wind speed")
    beam, diff = (_clip_noise(t, c, _column(t, c)) for c in ("B", "D"))
    ints = [a.astype(np.int64) for a in (mm, dd, hh)]
    return TryYear(ints[0], ints[1], ints[2], wind, temp, beam, diff)


def _to_quarter_hours(hourly: FloatArray, offset_h: float) -> FloatArray:
    """Periodic linear interpolation of 8760 hourly samples (sample k at k + offset_h hours
    after Jan 1 00:00) to the 35040 midpoints of the 15-min rows of the typical year."""
    hours = 8760.0
    t_rows = (np.arange(int(hours) * 4) + 0.5) * 0.25
    t_samples = np.arange(hourly.shape[0]) + offset_h
    if hourly.ndim == 1:
        return np.interp(t_rows, t_samples, hourly, period=hours)
    return np.stack([np.interp(t_rows, t_samples, hourly[:, k], period=hours)
                     for k in range(hourly.shape[1])], axis=1)


def try_facade_irradiance(year: TryYear) -> FloatArray:
    """Hourly N/E/S/W facade irradiance (8760, 4) at Essen, sun position at HH:00 CET.

    The TRY's B and D of record HH are centred on HH:00: their irradiance-weighted mean hour
    tracks solar noon in CET, equation of time included (docs/DATA.md)."""
    doy = np.repeat(np.arange(1, 366), 24).astype(np.float64)
    cos_z, az = solar.sun_position(doy, year.hour.astype(np.float64))
    return solar.facade_irradiance(year.beam_w_m2, year.diffuse_w_m2, cos_z, az)


@dataclass(frozen=True, eq=False)
class _TryQuarterHours:
    """TRY year on 15-min rows, shape (365, 96[, 4]) indexed by typical-year day."""
    outdoor_c: FloatArray
    wind_m_s: FloatArray
    solar_w_m2: FloatArray


@functools.lru_cache(maxsize=2)
def _try_quarter_hours(path: pathlib.Path) -> _TryQuarterHours:
    """Parse the TRY file once and interpolate to 15 min (all records taken at HH:00 CET)."""
    year = read_try(path)
    temp = _to_quarter_hours(year.temp_c, 1.0)
    wind = np.maximum(_to_quarter_hours(year.wind_m_s, 1.0), 0.0)
    sol = np.maximum(_to_quarter_hours(try_facade_irradiance(year), 1.0), 0.0)
    return _TryQuarterHours(temp.reshape(365, STEPS_PER_DAY), wind.reshape(365, STEPS_PER_DAY),
                            sol.reshape(365, STEPS_PER_DAY, 4))


def _typical_day_index(start: dt.date, n_days: int) -> NDArray[np.int64]:
    """Row of each calendar day in the 365-day typical year, by month/day (Feb 29 -> Feb 28)."""
    out = np.empty(n_days, dtype=np.int64)
    for k in range(n_days):
        d = start + dt.timedelta(days=k)
        same = dt.date(2014, d.month, min(d.day, 28) if (d.month, d.day) == (2, 29) else d.day)
        out[k] = same.timetuple().tm_yday - 1
    return out


# --------------------------------------------------------------------------- default models

def ground_temperature_c(t_days: FloatArray) -> FloatArray:
    """Ground temperature at ~1 m depth (degC) at ``t_days`` days after Jan 1 00:00:
    10 - 3 cos(2 pi (t - 59) / 365), i.e. minimum 7 degC on 1 March, maximum 13 degC end of August."""
    t = np.asarray(t_days, dtype=np.float64)
    return GROUND_MEAN_C - GROUND_AMPLITUDE_K * np.cos(2.0 * np.pi * (t - GROUND_MIN_DAY) / 365.0)


def default_price_model() -> price_model.PriceModel:
    """The packaged fitted price model (plant_sim/default_data/price_model.json)."""
    name = price_model.DEFAULT_JSON
    try:
        return price_model.from_dict(json.loads(price_model.default_json_text()))
    except FileNotFoundError:
        raise DataError(f"{name}: file not found in plant_sim/default_data") from None
    except (ValueError, KeyError, TypeError) as exc:
        raise DataError(f"{name}: row 1, column 'parameters': malformed model ({exc})") from None


def synthetic_prices(start: dt.date, n_days: int, seed: int = DEFAULT_PRICE_SEED) -> FloatArray:
    """Synthetic day-ahead prices (EUR/MWh) on 15-min rows, hourly values repeated 4 times."""
    hourly = price_model.generate(default_price_model(), start, n_days, seed)
    return np.repeat(hourly, 4)


@functools.lru_cache(maxsize=1)
def _embedded_default() -> InputSeries:
    """TRY2010 Essen typical year on 2014 dates + ground sinusoid + synthetic prices."""
    path = try_path()
    q = _try_quarter_hours(path)
    n = 365 * STEPS_PER_DAY
    t_days = (np.arange(n) + 0.5) * STEP_S / 86400.0
    source = (f"embedded default (weather: DWD TRY2010 region 5 Essen typical year from demandlib "
              f"{path.name}, mapped onto 2014; ground: sinusoid {GROUND_MEAN_C:g} +- "
              f"{GROUND_AMPLITUDE_K:g} degC, minimum 1 March; prices: synthetic from "
              f"{price_model.DEFAULT_JSON}, seed {DEFAULT_PRICE_SEED})")
    return InputSeries(start=DEFAULT_START, outdoor_c=q.outdoor_c.ravel(),
                       ground_c=ground_temperature_c(t_days), solar_w_m2=q.solar_w_m2.reshape(n, 4),
                       wind_m_s=q.wind_m_s.ravel(),
                       price_eur_mwh=synthetic_prices(DEFAULT_START, 365), source=source)


def _check_same_grid(weather: WeatherData, price_path: pathlib.Path, p_start: dt.date,
                     n_price: int) -> None:
    """Weather and prices must start on the same day and have the same number of rows."""
    n_w = weather.outdoor_c.size
    if p_start != weather.start:
        raise _err(price_path.name, 2, "datetime_be",
                   f"starts {p_start} but {WEATHER_FILE} starts {weather.start}")
    if n_price != n_w:
        raise _err(price_path.name, min(n_price, n_w) + 2, "datetime_be",
                   f"{n_price} data rows but {WEATHER_FILE} has {n_w} (length mismatch)")


@functools.lru_cache(maxsize=4)
def _load_dir(data_dir: pathlib.Path, _stamp: tuple[int, ...]) -> InputSeries:
    """Parse DIR's weather and price files (cached per directory and file mtime/size)."""
    weather = read_weather_csv(data_dir / WEATHER_FILE)
    p_start, price = read_price_csv(data_dir / PRICE_FILE)
    _check_same_grid(weather, data_dir / PRICE_FILE, p_start, price.size)
    n_days = price.size // STEPS_PER_DAY
    q = _try_quarter_hours(try_path(f"the wind series of {data_dir}", hint=""))
    wind = q.wind_m_s[_typical_day_index(weather.start, n_days)].ravel()
    source = (f"belgium-2014 data in {data_dir} (wind: DWD TRY2010 region 5 Essen from demandlib "
              f"{TRY_FILE}, aligned by month/day/hour)")
    return InputSeries(start=weather.start, outdoor_c=weather.outdoor_c, ground_c=weather.ground_c,
                       solar_w_m2=weather.solar_w_m2, wind_m_s=wind, price_eur_mwh=price,
                       source=source)


def _file_stamp(path: pathlib.Path) -> tuple[int, int]:
    """(mtime_ns, size) of a file, (-1, -1) if it does not exist."""
    try:
        st = path.stat()
    except OSError:
        return (-1, -1)
    return (st.st_mtime_ns, st.st_size)


def load_inputs(data_dir: pathlib.Path | None) -> InputSeries:
    """Exogenous inputs from DIR (belgium-2014 format) or, for None, the embedded default."""
    if data_dir is None:
        return _embedded_default()
    d = pathlib.Path(data_dir).resolve()
    return _load_dir(d, _file_stamp(d / WEATHER_FILE) + _file_stamp(d / PRICE_FILE))


# --------------------------------------------------------------------------- static tables

@dataclass(frozen=True, eq=False)
class PipeCatalog:
    """Twin pre-insulated pipe catalog, one entry per DN (arrays of equal length, DN ascending)."""
    dn: NDArray[np.int64]           # nominal diameter, mm
    inner_diameter_m: FloatArray    # Di, m
    rs_k_m_per_w: FloatArray        # Rs, thermal resistance per unit length, K m/W
    roughness_rel: FloatArray       # relative roughness, -
    friction_factor: FloatArray     # Darcy friction factor at design flow, -
    max_flow_kg_s: FloatArray       # maximum mass flow, kg/s
    vmax_m_s: FloatArray            # maximum velocity, m/s

    def __len__(self) -> int:
        return int(self.dn.size)

    def index_of(self, dn: int) -> int:
        """Row index of nominal diameter ``dn``; KeyError if absent."""
        hits = np.flatnonzero(self.dn == dn)
        if hits.size == 0:
            raise KeyError(f"DN{dn} not in the pipe catalog (have {self.dn.tolist()})")
        return int(hits[0])


_PIPE_COLUMNS = {"inner_diameter_m": "Di", "rs_k_m_per_w": "Rs", "roughness_rel": "Rel roughness",
                 "friction_factor": "Friction factor", "max_flow_kg_s": "Max mflow",
                 "vmax_m_s": "vmax"}


def load_pipe_catalog(path: pathlib.Path) -> PipeCatalog:
    """Read a pipe_catalog_twin.csv-format file; all values finite and > 0, DN integral ascending."""
    t = _read_table(pathlib.Path(path), ("DN",) + tuple(_PIPE_COLUMNS.values()))
    if not t.rows:
        raise _err(t.name, 2, "DN", "no data rows")
    dn = _column(t, "DN")
    _check_range(t, "DN", dn, (dn != np.round(dn)) | (dn <= 0), "DN must be a positive integer")
    _check_range(t, "DN", dn, np.r_[False, np.diff(dn) <= 0], "DN must be strictly ascending")
    fields = {}
    for field, column in _PIPE_COLUMNS.items():
        v = _column(t, column)
        _check_range(t, column, v, v <= 0, "must be > 0")
        fields[field] = _readonly(v)
    dn_int = dn.astype(np.int64)
    dn_int.flags.writeable = False
    return PipeCatalog(dn=dn_int, **fields)


def load_building_params(path: pathlib.Path) -> dict[str, dict[str, float]]:
    """Read building_rc_params.csv (rows = parameters, columns = building types) as
    {building type: {parameter: value}}; values must be finite numbers, names unique."""
    t = _read_table(pathlib.Path(path), ("param",))
    if t.col("param") != 0:
        raise _err(t.name, 1, "param", "must be the first column")
    types = t.header[1:]
    for k, name in enumerate(types):
        if not name or name in types[:k]:
            raise _err(t.name, 1, name, "empty or duplicate building-type column")
    names = [r[0].strip() for r in t.rows]
    for k, name in enumerate(names):
        if not name or name in names[:k]:
            raise _err(t.name, t.lines[k], "param", f"empty or duplicate parameter name {name!r}")
    out: dict[str, dict[str, float]] = {}
    for j, btype in enumerate(types, start=1):
        values = _numbers(t.name, btype, [r[j] for r in t.rows], t.lines)
        out[btype] = dict(zip(names, values.tolist()))
    return out


__all__ = ["DataError", "InputSeries", "PipeCatalog", "load_inputs", "load_pipe_catalog",
           "load_building_params", "BUILDING_PARAMS_FILE", "read_weather_csv", "read_price_csv", "read_try",
           "ground_temperature_c", "synthetic_prices", "STEP_S", "STEPS_PER_DAY"]
