"""Energy-arbitrage figures: the run's daily costs and metric M, and one day's power against the prices."""
from __future__ import annotations

import datetime as dt

import matplotlib.dates as mdates
import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from dhn.clock import QUARTER_H, QUARTERS_PER_DAY
from dhn.report.figure_base import (
    PAPER_M_BAND,
    arm_color,
    arm_label,
    clipped_scatter,
    day_values,
    new_figure,
    no_data,
    quarter_times,
    robust_limits,
    rolling_mean,
    step_xy,
)


def arbitrage_overview(run) -> Figure:
    """Daily cost (and cumulative) of every arm, metric M per day, outdoor temperature; on the right the
    controller's daily cost against the default's, and M against the outdoor temperature."""
    d = run.daily
    days = d["day"]
    fig = new_figure()
    gs = fig.add_gridspec(4, 2, width_ratios=[2.3, 1])
    ax_cost = fig.add_subplot(gs[0, 0])
    ax_cum = fig.add_subplot(gs[1, 0], sharex=ax_cost)
    ax_m = fig.add_subplot(gs[2, 0], sharex=ax_cost)
    ax_t = fig.add_subplot(gs[3, 0], sharex=ax_cost)
    ax_par = fig.add_subplot(gs[0:2, 1])
    ax_mt = fig.add_subplot(gs[2:4, 1])

    main, main_cost = run.main_arm, d["cost_eur"]
    base = d["baseline_cost_eur"]
    mpc = d["mpc_cost_eur"]
    lb = d["lower_bound_eur"]
    has_mpc = np.any(np.isfinite(mpc))
    lmpc = run.daily_cost_eur("lmpc") if "lmpc" in run.arms else None
    _daily_cost_panel(ax_cost, days, base, (main, main_cost), mpc if has_mpc else None, lmpc, lb)
    fig.suptitle(f"Energy arbitrage: daily cost, metric M, outdoor temperature\n{run.label}", fontsize=11)
    _cumulative_cost_panel(ax_cum, days, base, (main, main_cost), mpc if has_mpc else None, lmpc)

    m = d["metric_M"]
    lims = robust_limits(m)
    _metric_panel(ax_m, days, m, lims, main, mpc if has_mpc else None, base, lb)

    ax_t.plot(days, d["mean_outdoor_c"], color="#17becf", marker="o", ms=3)
    ax_t.set_ylabel("mean outdoor\ntemperature [°C]")
    ax_t.set_xlabel("day of run")

    _parity_panel(fig, ax_par, days, base, (main, main_cost), mpc if has_mpc else None)
    _metric_outdoor_panel(fig, ax_mt, days, m, d["mean_outdoor_c"], lims)
    for ax in (ax_cost, ax_cum, ax_m, ax_t, ax_par, ax_mt):
        ax.grid(alpha=0.3)
    ax_t.xaxis.set_major_locator(MaxNLocator(integer=True))
    for ax in (ax_cost, ax_cum, ax_m):
        ax.tick_params(labelbottom=False)
    return fig


def _daily_cost_panel(ax, days, base, main, mpc, lmpc, lb) -> None:
    """Each arm's daily cost and the lower bound (`main`: the run's arm and its costs; `mpc`, `lmpc`: None
    without that arm)."""
    name, fqi = main
    mk = dict(marker="o", ms=3, lw=1.2)
    ax.plot(days, base, color=arm_color("default"), label="default", **mk)
    ax.plot(days, fqi, color=arm_color(name), label=arm_label(name), **mk)
    if mpc is not None:
        ax.plot(days, mpc, color=arm_color("mpc"), label="MPC", **mk)
    if lmpc is not None:
        ax.plot(days, lmpc, color=arm_color("lmpc"), label="learned-model MPC", **mk)
    if np.any(np.isfinite(lb)):
        ax.plot(days, lb, color="0.6", ls=":", lw=1.0, label="lower bound")
    ax.set_ylabel("daily cost [€]")
    ax.legend(fontsize=8, ncol=4, loc="best")


def _cumulative_cost_panel(ax, days, base, main, mpc, lmpc) -> None:
    """Each arm's cumulative cost (missing days count 0) and its saving against the default over the run."""
    name, fqi = main
    def cum(y):
        return np.cumsum(np.nan_to_num(y, nan=0.0))
    ax.plot(days, cum(base), color=arm_color("default"), label="default")
    ax.plot(days, cum(fqi), color=arm_color(name), label=arm_label(name))
    if mpc is not None:
        ax.plot(days, cum(mpc), color=arm_color("mpc"), label="MPC")
    if lmpc is not None:
        ax.plot(days, cum(lmpc), color=arm_color("lmpc"), label="learned-model MPC")
    tot_b = np.nansum(base)
    if tot_b:
        txt = f"{arm_label(name)} saving: {100 * (1 - np.nansum(fqi) / tot_b):.1f} %"
        if mpc is not None:
            txt += f"   MPC saving: {100 * (1 - np.nansum(mpc) / tot_b):.1f} %"
        if lmpc is not None:
            txt += f"   learned-model MPC saving: {100 * (1 - np.nansum(lmpc) / tot_b):.1f} %"
        ax.text(0.01, 0.95, txt, transform=ax.transAxes, va="top", fontsize=8,
                bbox=dict(boxstyle="round", fc="white", ec="0.7", alpha=0.9))
    ax.set_ylabel("cumulative cost [€]")
    ax.legend(fontsize=8, loc="lower right")


def _metric_panel(ax, days, m, lims, name, mpc, base, lb) -> None:
    """Metric M per day (clipped to `lims`), its 7-day rolling mean, the paper's band and MPC's M."""
    ax.axhspan(*PAPER_M_BAND, color="#ff7f0e", alpha=0.2, label="paper: M ≈ 0.6–0.7")
    ax.axhline(0, color="0.4", lw=0.8)
    ax.axhline(1, color="0.6", lw=0.8, ls=":")
    clipped_scatter(ax, days, m, lims, s=14, color=arm_color(name), label="M (daily)", zorder=3)
    ax.plot(days, rolling_mean(m, 7), color="k", lw=1.6, label="7-day rolling mean")
    if mpc is not None:
        m_mpc = np.array([_m(c, b, l) for c, b, l in zip(mpc, base, lb)])
        ax.plot(days, m_mpc, color=arm_color("mpc"), lw=0.9, ls="--", label="M of MPC")
    ax.set_ylim(*lims)
    ax.set_ylabel("metric M [-]")
    ax.legend(fontsize=7, ncol=2, loc="best")


def _parity_panel(fig: Figure, ax, days, base, main, mpc) -> None:
    """The controller's (and MPC's) daily cost against the default's, coloured by day."""
    name, fqi = main
    ok = np.isfinite(base) & np.isfinite(fqi)
    if ok.any():
        sc = ax.scatter(base[ok], fqi[ok], c=days[ok], cmap="viridis", s=16, label=arm_label(name))
        if mpc is not None:
            okm = ok & np.isfinite(mpc)
            ax.scatter(base[okm], mpc[okm], c=days[okm], cmap="viridis", marker="s", s=12,
                       edgecolors=arm_color("mpc"), linewidths=0.6, label="MPC")
        lo = np.nanmin(np.r_[base[ok], fqi[ok]])
        hi = np.nanmax(np.r_[base[ok], fqi[ok]])
        pad = 0.05 * (hi - lo + 1)
        ax.plot([lo - pad, hi + pad], [lo - pad, hi + pad], color="0.5", lw=0.8, ls="--", label="equal cost")
        ax.plot([lo - pad, hi + pad], [0.8 * (lo - pad), 0.8 * (hi + pad)], color="#ff7f0e", lw=0.8,
                ls=":", label="−20 % (paper, cold days)")
        fig.colorbar(sc, ax=ax, label="day of run", ticks=MaxNLocator(integer=True))
        ax.legend(fontsize=7, loc="upper left")
    else:
        no_data(ax)
    ax.set_xlabel("default daily cost [€]")
    ax.set_ylabel("controller daily cost [€]")


def _metric_outdoor_panel(fig: Figure, ax, days, m, outdoor_c, lims) -> None:
    """Metric M of each day against its mean outdoor temperature, coloured by day."""
    okt = np.isfinite(m) & np.isfinite(outdoor_c)
    ax.axhspan(*PAPER_M_BAND, color="#ff7f0e", alpha=0.2)
    ax.axhline(0, color="0.4", lw=0.8)
    if okt.any():
        sc2 = ax.scatter(outdoor_c[okt], np.clip(m[okt], *lims), c=days[okt], cmap="viridis", s=16)
        fig.colorbar(sc2, ax=ax, label="day of run", ticks=MaxNLocator(integer=True))
    else:
        no_data(ax, "no metric M")
    ax.set_ylim(*lims)
    ax.set_xlabel("daily mean outdoor temperature [°C]")
    ax.set_ylabel("metric M [-]")


def _m(cost, base, lb):
    """Metric M of one day: (cost - default) / (lower bound - default); NaN when undefined."""
    if not (np.isfinite(cost) and np.isfinite(base) and np.isfinite(lb)) or abs(lb - base) < 1e-9:
        return np.nan
    return (cost - base) / (lb - base)


def power_snapshot(run, day: int, arms: list[str]) -> Figure:
    """Day `day`: the electricity and heat prices above, each arm's CHP power and the day's cost below."""
    q0 = day * QUARTERS_PER_DAY
    t_s = quarter_times(run.start_dt, q0, QUARTERS_PER_DAY)
    t_e = t_s[-1] + dt.timedelta(minutes=15)
    fig = new_figure()
    ax1, ax2 = fig.subplots(2, 1, sharex=True, gridspec_kw=dict(height_ratios=[1, 1.5]))
    price = day_values(run.extra("price_eur_mwh"), q0)
    lam = day_values(run.extra("lambda_eur_mwh"), q0)
    if price is not None:
        ax1.plot(*step_xy(t_s, price, t_e), drawstyle="steps-post", color="#9467bd", lw=1.5,
                 label="day-ahead electricity price")
    if lam is not None:
        ax1.plot(*step_xy(t_s, lam, t_e), drawstyle="steps-post", color="#8c564b", lw=1.0, ls="--",
                 label="effective heat price λ (CHP)")
    if price is None and lam is None:
        no_data(ax1, "no price series")
    ax1.set_ylabel("price [€/MWh]")
    ax1.legend(fontsize=8, loc="best")
    ax1.set_title(f"Power snapshot of day {day} ({run.date_of(day)})\n{run.label}", fontsize=11)
    costs = []
    for a in arms:
        p = day_values(run.series(a, "chp_kw"), q0)
        if p is None:
            continue
        ax2.plot(*step_xy(t_s, p, t_e), drawstyle="steps-post", color=arm_color(a),
                 lw=1.6 if a == run.main_arm else 1.2, label=arm_label(a))
        if lam is not None:
            costs.append(f"{a}: {np.sum(p / 1000 * lam * QUARTER_H):.0f} €")
    if costs:
        ax2.text(0.01, 0.97, "day cost  " + "   ".join(costs), transform=ax2.transAxes, va="top", fontsize=9,
                 bbox=dict(boxstyle="round", fc="white", ec="0.7", alpha=0.9))
    if run.p_max_kw:
        ax2.axhline(run.p_max_kw, color="0.5", lw=0.8, ls=":", label=f"CHP max {run.p_max_kw:.0f} kW")
    ax2.set_ylim(0, (run.p_max_kw or ax2.get_ylim()[1]) * 1.12)
    ax2.set_ylabel("mean CHP thermal power [kW]")
    ax2.set_xlabel("time of day")
    ax2.legend(fontsize=8, loc="upper right")
    loc = mdates.HourLocator(byhour=range(0, 24, 3))
    ax2.xaxis.set_major_locator(loc)
    ax2.xaxis.set_major_formatter(mdates.DateFormatter("%H:%M"))
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    return fig
