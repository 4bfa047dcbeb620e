"""report.md's forecast section: the weather-forecast errors a run's controllers really had, by lead time,
beside the configured error model (docs/FORECASTS.md).

For every forecast other than `perfect` among summary.json's `information.<arm>.forecast`, the run's
ForecastProvider is rebuilt as the engine builds it (dhn.plant_sim.world.forecast_provider with the run's seed)
on the run's data, and the forecasts issued during the run are scored against the truth
(plant_sim.forecast.realized_error_by_lead) beside the model's own numbers (configured_error_by_lead).
`forecast_section` is the one function that reads files (the run's data folder); the rest is pure.
"""
from __future__ import annotations

import datetime as dt
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from dhn.errors import DhnError
from dhn.plant_sim.data import InputSeries, load_inputs
from dhn.plant_sim.forecast import (
    DEFAULT_LEAD_BINS_H,
    ForecastProvider,
    configured_error_by_lead,
    realized_error_by_lead,
)
from dhn.plant_sim.world import PERFECT, forecast_provider, resolve_information

log = logging.getLogger(__name__)

SECTION_TITLE = "## Forecast errors the controllers had"
EMBEDDED_PREFIX = "embedded default"
"""How summary.json's `data_source` of a run on the embedded default data begins (dhn.plant_sim.data)."""

QUANTITY_ROWS: tuple[tuple[str, str, str, str], ...] = (
    ("outdoor_c", "Outdoor temperature", "K", ".2f"),
    ("ghi_w_m2", "Irradiance (GHI estimated from the facades, daylight rows)", "W/m²", ".0f"),
    ("wind_m_s", "Wind", "m/s", ".2f"),
)
"""(key of the error dicts, heading, unit, number format) per scored quantity."""


@dataclass(frozen=True)
class ForecastErrors:
    """One forecast kind of a run: its label, the arms that got it, the issues scored out of those issued
    during the run, and the realized and configured error by lead (plant_sim.forecast's dicts)."""

    label: str
    arms: tuple[str, ...]
    issued: int
    realized: dict
    configured: dict


@dataclass(frozen=True)
class RunWindow:
    """The run's quarter-hours in its data: rows [start_row, end_row)."""

    start_row: int
    end_row: int


def non_perfect_forecasts(summary: dict) -> dict[str, tuple[str, ...]]:
    """Forecast label -> the arms that got it, for every arm of `information` whose forecast is not perfect."""
    info = summary.get("information")
    out: dict[str, list[str]] = {}
    for arm, entry in (info.items() if isinstance(info, dict) else ()):
        label = entry.get("forecast") if isinstance(entry, dict) else None
        if isinstance(label, str) and label != PERFECT.label:
            out.setdefault(label, []).append(str(arm))
    return {label: tuple(arms) for label, arms in out.items()}


def run_window(summary: dict, inputs: InputSeries) -> RunWindow:
    """The rows of the run (`start`, `days` of summary.json) in `inputs`; DhnError outside the data."""
    start = dt.date.fromisoformat(str(summary["start"]))
    first = inputs.row_of(start)
    return RunWindow(first, first + int(summary["days"]) * inputs.steps_per_day)


def scored_steps(provider: ForecastProvider, window: RunWindow) -> tuple[int, int, int]:
    """(first_step, end_step, issued) for realized_error_by_lead: the issues made during the run (the only ones
    its controllers read), each scored when its whole horizon lies in the data; `issued` counts them all."""
    issued = sum(1 for t in provider.issue_steps if window.start_row <= t < window.end_row)
    end = min(len(provider.inputs.outdoor_c), window.end_row - 1 + provider.horizon_steps)
    return window.start_row, end, issued


def forecast_errors(summary: dict, inputs: InputSeries,
                    lead_bins_h: Sequence[float] = DEFAULT_LEAD_BINS_H) -> list[ForecastErrors]:
    """The realized and configured error by lead of every non-perfect forecast of the run, on `inputs` (the run's
    data). DhnError on a forecast label or run period this code cannot rebuild."""
    seed = int(summary.get("seed", 0) or 0)
    window = run_window(summary, inputs)
    out = []
    for label, arms in non_perfect_forecasts(summary).items():
        info = resolve_information(forecast=label)
        provider = forecast_provider(info, inputs, seed)
        first, end, issued = scored_steps(provider, window)
        out.append(ForecastErrors(label, arms, issued,
                                  realized_error_by_lead(provider, lead_bins_h, first_step=first, end_step=end),
                                  configured_error_by_lead(info.forecast, lead_bins_h, provider.horizon_h,
                                                           provider.steps_per_hour)))
    return out


def _num(v: float | None, spec: str) -> str:
    """`v` formatted, "n/a" for None (an empty bin)."""
    return "n/a" if v is None else f"{v:{spec}}"


def quantity_table(errors: ForecastErrors, key: str, unit: str, spec: str) -> list[str]:
    """Markdown rows of one quantity: a row per lead-time bin, realized against configured bias and RMSE."""
    edges = errors.realized["lead_bins_h"]
    real, conf = errors.realized[key], errors.configured.get(key)
    lines = [f"| lead | realized bias [{unit}] | configured bias [{unit}] | realized RMSE [{unit}] | "
             f"configured RMSE [{unit}] | scored rows |", "|---|---|---|---|---|---|"]
    for i in range(len(edges) - 1):
        c_mean = "no model" if conf is None else _num(conf["mean"][i], spec)
        c_rms = "no model" if conf is None else _num(conf["rms"][i], spec)
        lines.append(f"| {edges[i]:g}–{edges[i + 1]:g} h | {_num(real['mean'][i], spec)} | {c_mean} | "
                     f"{_num(real['rms'][i], spec)} | {c_rms} | {real['count'][i]} |")
    return lines


def errors_lines(errors: ForecastErrors, seed: int) -> list[str]:
    """The markdown of one forecast kind: a line on what was scored, then a table per quantity."""
    lines = [f"### `{errors.label}` (arms {', '.join(errors.arms)})", "",
             f"{errors.realized['issues']} of the {errors.issued} forecasts issued during the run scored (not those "
             f"whose horizon reaches past the end of the data), errors seeded with the run's seed {seed}. "
             "Bias is the mean of forecast − truth; configured is the error model's own (unclipped for GHI).", ""]
    for key, heading, unit, spec in QUANTITY_ROWS:
        lines += [f"{heading}:", ""] + quantity_table(errors, key, unit, spec) + [""]
    return lines


def section_lines(summary: dict, inputs: InputSeries) -> list[str]:
    """report.md's forecast section of a run with non-perfect forecasts, on the run's data `inputs`."""
    lines = [SECTION_TITLE, "",
             f"The forecasts the controllers read, rebuilt from the run's seed on {inputs.source}, scored against "
             "that data's truth by lead time (docs/FORECASTS.md).", ""]
    recorded = summary.get("data_source")
    if isinstance(recorded, str) and recorded != inputs.source:
        lines += [f"Note: the run recorded the data {recorded}; these numbers use the data above.", ""]
    for errors in forecast_errors(summary, inputs):
        lines += errors_lines(errors, int(summary.get("seed", 0) or 0))
    return lines


def recorded_data_dir(summary: dict) -> tuple[bool, Path | None]:
    """(known, folder) of the run's data from summary.json: `data_dir` (None: the embedded default), else an
    embedded-default `data_source`; (False, None) when the summary does not say (a run from before `data_dir`)."""
    if "data_dir" in summary:
        d = summary["data_dir"]
        return True, None if d is None else Path(str(d))
    source = summary.get("data_source")
    if isinstance(source, str) and source.startswith(EMBEDDED_PREFIX):
        return True, None
    return False, None


def forecast_section(summary: dict, run_dir: Path, data: Path | None = None) -> list[str]:
    """report.md's forecast section: [] when every arm had perfect forecasts; else the tables, on `data` (the
    `--data DIR` of `dhn report`) or the data folder summary.json records, or one line on how to get them."""
    if not non_perfect_forecasts(summary):
        return []
    hint = f"`dhn report {run_dir} --data DIR` with the run's data folder"
    known, folder = (True, data) if data is not None else recorded_data_dir(summary)
    if not known:
        return [SECTION_TITLE, "", f"Not computed: summary.json names no data folder (data_source: "
                f"{summary.get('data_source', 'n/a')}); run {hint}.", ""]
    try:
        return section_lines(summary, load_inputs(folder))
    except (DhnError, OSError, KeyError, ValueError) as e:
        log.warning("forecast errors not computed: %s", e)
        where = "the embedded default data" if folder is None else folder
        return [SECTION_TITLE, "", f"Not computed from {where} ({type(e).__name__}: {e}); run {hint}.", ""]
