"""Peak-shaving figures: the run's daily peaks and load-duration curves, and one day's power profile."""
from __future__ import annotations

import datetime as dt

import matplotlib.dates as mdates
import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from dhn.clock import QUARTER_H, QUARTERS_PER_DAY
from dhn.report import figure_base as fb
from dhn.report.figure_base import arm_color, arm_label, band, new_figure, no_data, quarter_times, step_xy


def load_duration(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(hours at or above, power kW): the quarter-hour powers sorted from the largest."""
    p = np.sort(np.asarray(p, float)[np.isfinite(p)])[::-1]
    return np.arange(1, p.size + 1) * QUARTER_H, p


def peak_windows(n_days: int, span: int = 50) -> list[tuple[str, int, int]]:
    """[(title, first_day, end_day)] for the load-duration panels: the first and the last `span` days
    (they overlap for runs shorter than 2 x span, as in the paper's 80-day runs), halves if shorter."""
    if n_days >= span:
        return [(f"first {span} days", 0, span), (f"last {span} days", n_days - span, n_days)]
    if n_days >= 2:
        h = n_days // 2
        return [(f"first half (days 0–{h - 1})", 0, h), (f"second half (days {h}–{n_days - 1})", h, n_days)]
    return [("all days", 0, n_days)]


def peak_overview(run, main: str = "fqi", base: str = "default") -> Figure:
    """Daily peaks of `main` and `base` with the flat bound, the outdoor temperature, and the load-duration
    curves of the first and last days (peak_windows)."""
    d = run.daily
    days = d["day"]
    fig = new_figure()
    wins = peak_windows(run.n_days)
    gs = fig.add_gridspec(3, len(wins), height_ratios=[1.3, 0.8, 1.3])
    ax_p = fig.add_subplot(gs[0, :])
    ax_t = fig.add_subplot(gs[1, :], sharex=ax_p)
    mk = dict(marker="o", ms=3, lw=1.2)
    ax_p.plot(days, d["baseline_peak_kw"], color=arm_color(base), label="default", **mk)
    ax_p.plot(days, d["peak_kw"], color=arm_color(main), label="FQI", **mk)
    flat = run.daily_mean_power_kw(base)
    if flat is not None:
        ax_p.plot(days, flat[:len(days)], color="#ff7f0e", ls="--", lw=1.2,
                  label="flat bound (default daily energy / 24 h)")
    red = run.peak_reduction(last=30)
    title = "Peak shaving: daily peaks"
    if red is not None:
        title += f" (reduction over the last {min(30, run.n_days)} days: {red:.1f} %)"
    ax_p.set_title(f"{title}\n{run.label}", fontsize=11)
    ax_p.set_ylabel("daily peak of 15-min\nCHP power [kW]")
    ax_p.legend(fontsize=8, ncol=3, loc="best")
    ax_p.tick_params(labelbottom=False)
    ax_t.plot(days, d["mean_outdoor_c"], color="#17becf", marker="o", ms=3)
    ax_t.set_ylabel("mean outdoor\ntemperature [°C]")
    ax_t.set_xlabel("day of run")
    ax_t.xaxis.set_major_locator(MaxNLocator(integer=True))
    pm = run.series(main, "chp_kw")
    pb = run.series(base, "chp_kw")
    first_ax = None
    for i, (title, a, b) in enumerate(wins):
        ax = fig.add_subplot(gs[2, i], sharey=first_ax)
        first_ax = first_ax or ax
        sl = slice(a * QUARTERS_PER_DAY, b * QUARTERS_PER_DAY)
        drawn = False
        for name, p in ((base, pb), (main, pm)):
            if p is None:
                continue
            h, v = load_duration(p[sl])
            if v.size:
                ax.plot(h, v, color=arm_color(name), lw=1.5, label=arm_label(name))
                drawn = True
        if flat is not None:
            fb = np.nanmean(flat[a:b]) if b > a else np.nan
            if np.isfinite(fb):
                ax.axhline(fb, color="#ff7f0e", ls="--", lw=1.0, label="flat bound (mean)")
        if not drawn:
            no_data(ax, "no power series")
        ax.set_title(f"load-duration curve, {title}", fontsize=10)
        ax.set_xlabel("duration [h]")
        if i == 0:
            ax.set_ylabel("CHP thermal power [kW]")
        ax.legend(fontsize=7, loc="upper right")
        ax.grid(alpha=0.3)
    for ax in (ax_p, ax_t):
        ax.grid(alpha=0.3)
    return fig


def peak_profile(run, day: int, arms: list[str], base: str = "default") -> Figure:
    """Day `day`: each arm's CHP power and setpoint against the flat bound, and its mean indoor air."""
    q0 = day * QUARTERS_PER_DAY
    t_s = quarter_times(run.start_dt, q0, QUARTERS_PER_DAY)
    t_e = t_s[-1] + dt.timedelta(minutes=15)
    fig = new_figure()
    ax1, ax2 = fig.subplots(2, 1, sharex=True, gridspec_kw=dict(height_ratios=[2, 1]))
    peaks = []
    for a in arms:
        p = fb.day_values(run.series(a, "chp_kw"), q0)
        if p is None:
            continue
        ax1.plot(*step_xy(t_s, p, t_e), drawstyle="steps-post", color=arm_color(a), lw=1.6, label=arm_label(a))
        peaks.append(f"{a}: {np.nanmax(p):.0f} kW")
        sp = fb.day_values(run.series(a, "setpoint_kw"), q0)
        if sp is not None and np.any(np.isfinite(sp)):
            ax1.plot(*step_xy(t_s, sp, t_e), drawstyle="steps-post", color=arm_color(a), lw=1.0, ls="--",
                     label=f"{a} setpoint")
        m = fb.day_values(run.series(a, "mean_air_c"), q0)
        if m is not None:
            ax2.plot(quarter_times(run.start_dt, q0, QUARTERS_PER_DAY, end=True), m,
                     color=arm_color(a), lw=1.4, label=f"{a}: mean air")
    flat = run.daily_mean_power_kw(base)
    if flat is not None and day < len(flat) and np.isfinite(flat[day]):
        ax1.axhline(flat[day], color="#ff7f0e", ls="--", lw=1.3,
                    label=f"flat bound {flat[day]:.0f} kW (default energy / 24 h)")
    if peaks:
        ax1.text(0.01, 0.97, "daily peak  " + "   ".join(peaks), transform=ax1.transAxes, va="top", fontsize=9,
                 bbox=dict(boxstyle="round", fc="white", ec="0.7", alpha=0.9))
    ax1.set_ylim(bottom=0, top=max(ax1.get_ylim()[1] * 1.1, 1.0))
    ax1.set_ylabel("15-min mean CHP power [kW]")
    ax1.set_title(f"Peak-shaving power profile of day {day} ({run.date_of(day)})\n{run.label}", fontsize=11)
    ax1.legend(fontsize=8, loc="lower right", ncol=2)
    band(ax2, *run.band)
    ax2.set_ylabel("mean indoor air [°C]")
    ax2.set_xlabel("time of day")
    ax2.legend(fontsize=7, loc="best", ncol=3)
    ax2.xaxis.set_major_locator(mdates.HourLocator(byhour=range(0, 24, 3)))
    ax2.xaxis.set_major_formatter(mdates.DateFormatter("%H:%M"))
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    return fig
