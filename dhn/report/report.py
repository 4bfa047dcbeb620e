"""`dhn report RUN_DIR`: the paper's evaluation figures and a results table from a finished run folder.

Reads RUN_DIR/summary.json (required), timeseries.npz and tuples.npz (optional), writes the
PNGs that apply to the run's arms and objective into RUN_DIR/figures/ and RUN_DIR/report.md,
printing one line (the path) per written file. A missing or malformed RUN_DIR or summary.json
is a one-line error naming it, exit code 2; any other missing piece only drops what needs it
(with a warning on stderr). Exit code 1 when a figure that applied failed to render.

The run folder is read by dhn.report.run_data, the numbers and report.md come from dhn.report.results,
the figures from dhn.report.figures, the policy maps are refitted by dhn.aggregator.policy_map.
"""
from __future__ import annotations

import os
import sys
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np

from dhn.aggregator.choices import FQI_CONTROLLERS
from dhn.aggregator.peak import RUNNING_MAX_FEATURE
from dhn.aggregator.policy_map import (
    ArbitragePolicyMap,
    PeakDailyPolicyMap,
    PeakQuarterPolicyMap,
    arbitrage_policy_map,
    peak_daily_policy_map,
    peak_quarter_policy_map,
)
from dhn.clock import QUARTERS_PER_DAY
from dhn.errors import DhnError, fail
from dhn.report.forecast_table import forecast_section
from dhn.report.results import results, write_markdown
from dhn.report.run_data import ReportInputError, RunData, load_run
from dhn.report.sweep_report import render_sweep_report


# ---------------------------------------------------------------------------- policy fits
def _seed(run: RunData) -> int:
    return int(run.summary.get("seed", 0) or 0)


def fit_peak_policy(run: RunData, n_grid: int = 41) -> PeakDailyPolicyMap:
    """Greedy daily setpoint of an FQI policy fitted on the run's tuples over a state grid."""
    t = run.tuples
    return peak_daily_policy_map(t["x"], t["u"], t["c"], t["x_next"], run.p_max_kw, _seed(run), n_grid=n_grid)


def fit_peak_quarter_policy(run: RunData, day: int, n_grid: int = 45) -> PeakQuarterPolicyMap:
    """Greedy setpoint of the quarter-hour peak learner fitted on the run's tuples as the controller does each
    morning, over (quarter-hour, running maximum), the other features at day `day`'s recorded values."""
    t = run.tuples
    return peak_quarter_policy_map(t["x"], t["u"], t["c"], t["x_next"], t["day"], day, run.p_max_kw, _seed(run),
                                   power_kw=t.get("power_kw"), n_grid=n_grid)


def fit_arbitrage_policy(run: RunData, day: int, n_air: int = 41) -> ArbitragePolicyMap:
    """Greedy action of an FQI policy fitted on the run's tuples (costs priced at `day`'s heat price,
    as the controller does each morning) over (quarter-hour, mean air temp), other features at median."""
    t = run.tuples
    lam = run.extra("lambda_eur_mwh")
    lam_day = None
    if lam is not None and len(lam) >= (day + 1) * QUARTERS_PER_DAY:
        lam_day = lam[day * QUARTERS_PER_DAY:(day + 1) * QUARTERS_PER_DAY]
    return arbitrage_policy_map(t["x"], t["u"], t["c"], t["x_next"], run.p_max_kw, _seed(run),
                                feature_names=[str(s) for s in t.get("feature_names", [])],
                                lam_day_eur_mwh=lam_day, power_kw=t.get("power_kw"), n_air=n_air)


# ---------------------------------------------------------------------------- report
def snapshot_day(run: RunData, d=None) -> int:
    """The 'mature' day of the snapshot/profile figures: `d` (negative counts from the end),
    else $DHN_REPORT_DAY, else the last day."""
    if d is None:
        d = os.environ.get("DHN_REPORT_DAY")
    n = run.n_quarters // QUARTERS_PER_DAY or run.n_days
    try:
        d = int(d) if d is not None else n - 1
    except ValueError:
        d = n - 1
    if d < 0:
        d += n
    return int(min(max(d, 0), n - 1))


@dataclass
class FigureWriter:
    """Renders the figures one at a time into `figdir`: a figure that fails becomes a note (and sets `failed`)
    without losing the others; each written path is printed on `out`."""

    figdir: Path
    save: Callable
    out: TextIO
    err: TextIO
    notes: list[str]
    written: list[Path] = field(default_factory=list)
    failed: bool = False

    def emit(self, name: str, make: Callable) -> None:
        """Draw `make()` (None: nothing applies) and save it as `name`."""
        try:
            fig = make()
            if fig is None:
                return
            path = self.save(fig, self.figdir / name)
        except Exception as e:  # one figure's failure must not lose the others
            self.failed = True
            msg = f"{name}: not rendered ({type(e).__name__}: {e})"
            self.notes.append(msg)
            print(f"dhn report: warning: {msg}", file=self.err)
            if os.environ.get("DHN_REPORT_DEBUG"):
                traceback.print_exc(file=self.err)
            return
        self.written.append(path)
        print(path, file=self.out, flush=True)

    def skip(self, msg: str) -> None:
        """A figure that does not apply: say why in the notes."""
        self.notes.append(msg)


def draw_figures(run: RunData, snap: int, F, w: FigureWriter) -> None:
    """Every figure that applies to the run's arms, objective and files (`F`: dhn.report.figures)."""
    have_ts = any(run.series(x, "chp_kw") is not None for x in run.arms)
    # 1. tracking: an arm that was given setpoints (random first, then fqi)
    track = [x for x in ("random", *FQI_CONTROLLERS) if x in run.arms and run.has_setpoints(x)]
    track += [x for x in run.arms if x not in track and x not in ("default", "mpc") and run.has_setpoints(x)]
    if track:
        w.emit("tracking.png", lambda: F.tracking(run, track[0]))
    elif run.controller != "default":
        w.skip("tracking.png: no setpoint series in timeseries.npz")
    comparison = run.compared
    first = ("default", "mpc", *FQI_CONTROLLERS, "random")
    power_arms = [x for x in first if x in run.arms] + [x for x in run.arms if x not in first]
    if run.objective == "arbitrage":
        if comparison and np.any(np.isfinite(run.daily["baseline_cost_eur"])):
            w.emit("arbitrage_overview.png", lambda: F.arbitrage_overview(run))
        elif run.compared:
            w.skip("arbitrage_overview.png: no default-controller costs in summary.json")
        if have_ts:
            w.emit("power_snapshot.png", lambda: F.power_snapshot(run, snap, power_arms))
        else:
            w.skip("power_snapshot.png: no power series")
    else:
        if comparison:
            w.emit("peak_overview.png", lambda: F.peak_overview(run, main=run.main_arm))
        if have_ts:
            w.emit("peak_profile.png", lambda: F.peak_profile(run, snap, power_arms))
        else:
            w.skip("peak_profile.png: no power series")
    if (run.summary.get("bound") or {}).get("frontier"):
        w.emit("bound_frontier.png", lambda: F.frontier(run))
    if run.tuples is not None:
        w.emit("policy_map.png", policy_map_maker(run, snap, F))
    elif run.controller in FQI_CONTROLLERS:
        w.skip("policy_map.png: no tuples.npz")


def policy_map_maker(run: RunData, snap: int, F) -> Callable:
    """The policy-map figure of the run's learner (refitted on its tuples when called)."""
    names = [str(s) for s in run.tuples.get("feature_names", [])]
    if run.objective == "peak" and names[-1:] == [RUNNING_MAX_FEATURE]:
        return lambda: F.policy_map_peak_quarter(fit_peak_quarter_policy(run, snap), run.label, run.p_max_kw, snap)
    if run.objective == "peak":
        return lambda: F.policy_map_peak(fit_peak_policy(run), run.label, run.p_max_kw, band_c=run.band)
    return lambda: F.policy_map_arbitrage(fit_arbitrage_policy(run, snap), run.label, run.p_max_kw, snap,
                                          band_c=run.band)


def render_report(run_dir: Path, day: int | None = None, out=None, err=None, data: Path | None = None) -> int:
    """Render the figures and report.md; return the exit code (raises ReportInputError). `data`: the run's data
    folder for the forecast-error section (default: the one summary.json records)."""
    out = sys.stdout if out is None else out
    err = sys.stderr if err is None else err
    try:
        from dhn.report import figures as F  # matplotlib: the optional `figures` extra
    except ImportError as e:
        raise ReportInputError(f"dhn report draws with matplotlib: pip install 'dhn-tcl-control[figures]' "
                               f"({e})") from None

    run = load_run(Path(run_dir))
    notes = list(run.warnings)
    for msg in run.warnings:
        print(f"dhn report: warning: {msg}", file=err)
    writer = FigureWriter(figdir=run.run_dir / "figures", save=F.save, out=out, err=err, notes=notes)
    draw_figures(run, snapshot_day(run, day), F, writer)

    res = results(run)
    md = write_markdown(run, res, writer.written, notes)
    forecast = forecast_section(run.summary, run.run_dir, data)
    if forecast:
        md = md.rstrip("\n") + "\n\n" + "\n".join(forecast)
    rp = run.run_dir / "report.md"
    tmp = rp.with_name(".report.md.tmp")
    tmp.write_text(md)
    os.replace(tmp, rp)
    print(rp, file=out, flush=True)
    return 1 if writer.failed else 0


def cmd_report(args) -> int:
    """`dhn report RUN_DIR` (args.run_dir: Path; optional args.day: the snapshot day, default the last; optional
    args.data: the run's data folder, `--data DIR`); a sweep folder (with sweep.json) gets the sweep's comparison
    (dhn/report/sweep_report.py)."""
    try:
        if (Path(args.run_dir) / "sweep.json").is_file():
            return render_sweep_report(Path(args.run_dir))
        data = getattr(args, "data", None)
        return render_report(Path(args.run_dir), getattr(args, "day", None), data=None if data is None else Path(data))
    except DhnError as e:
        return fail(str(e), e.exit_code)
