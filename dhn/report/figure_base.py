"""The figures' common kit: arm styles, a headless figure, atomic PNG saving, time axes and the comfort band.

Nothing here touches pyplot's global state (figures are drawn on the Agg canvas), so it works headless
and inside tests. matplotlib is the `figures` extra: the report imports these modules only when it draws.
"""
from __future__ import annotations

import datetime as dt
import os
from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # headless; no-op when pyplot was never imported
import matplotlib.dates as mdates  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402

from dhn.clock import QUARTERS_PER_DAY  # noqa: E402
from dhn.physics import COMFORT_MAX_C, COMFORT_MIN_C  # noqa: E402

PAPER_M_BAND = (0.6, 0.7)
"""The paper's metric M after 40-60 days of learning."""
FIGSIZE = (10.0, 7.0)
DPI = 120
POLICY_CMAP = "YlOrRd"

ARM_STYLE = {
    "default": dict(color="#444444", label="default (thermostats)"),
    "fqi": dict(color="#d62728", label="FQI (this work)"),
    "fqi-paper": dict(color="#e377c2", label="FQI (the paper's configuration)"),
    "mpc": dict(color="#1f77b4", label="MPC (perfect foresight)"),
    "lmpc": dict(color="#ff7f0e", label="learned-model MPC"),
    "rule": dict(color="#8c564b", label="rule (cheapest quarters)"),
    "random": dict(color="#2ca02c", label="random setpoints"),
}


def arm_color(name: str) -> str:
    return ARM_STYLE.get(name, {}).get("color", "#9467bd")


def arm_label(name: str) -> str:
    return ARM_STYLE.get(name, {}).get("label", name)


def new_figure(figsize=FIGSIZE) -> Figure:
    fig = Figure(figsize=figsize, dpi=DPI)
    FigureCanvasAgg(fig)
    return fig


def save(fig: Figure, path: Path) -> Path:
    """Tight layout, write `path` (PNG) via a temporary name, return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fig.tight_layout()
    except Exception:  # tight_layout can fail on odd axes combinations; the figure is still fine
        pass
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=DPI, format="png")
    os.replace(tmp, path)
    return path


# --------------------------------------------------------------------------- helpers
def quarter_times(start: dt.datetime, q0: int, n: int, end: bool = False) -> np.ndarray:
    """Datetimes of quarters q0..q0+n-1 (their starts, or their ends when `end`)."""
    off = 1 if end else 0
    return np.array([start + dt.timedelta(minutes=15 * (q0 + i + off)) for i in range(n)])


def day_values(series: np.ndarray | None, q0: int) -> np.ndarray | None:
    """The day of quarter-hours q0 .. q0 + 95 of a run series; None when the series is missing or ends sooner."""
    if series is None or len(series) < q0 + QUARTERS_PER_DAY:
        return None
    return series[q0:q0 + QUARTERS_PER_DAY]


def step_xy(t_start: np.ndarray, values: np.ndarray, last_end):
    """x/y for a 'steps-post' plot of per-quarter means: repeat the last value at the end time."""
    return np.append(t_start, last_end), np.append(values, values[-1] if len(values) else np.nan)


def date_axis(ax) -> None:
    loc = mdates.AutoDateLocator(minticks=3, maxticks=10)
    ax.xaxis.set_major_locator(loc)
    ax.xaxis.set_major_formatter(mdates.ConciseDateFormatter(loc))


def rolling_mean(y: np.ndarray, window: int = 7) -> np.ndarray:
    """Trailing NaN-aware mean over `window` days (NaN until half a window of values exists)."""
    y = np.asarray(y, float)
    out = np.full_like(y, np.nan)
    need = 1
    for i in range(len(y)):
        w = y[max(0, i - window + 1):i + 1]
        w = w[np.isfinite(w)]
        if w.size >= need:
            out[i] = w.mean()
    return out


def robust_limits(y, lo_min=-0.5, hi_min=1.1, clip=3.0):
    """y-limits that always show [lo_min, hi_min] and at most [-clip, clip]."""
    y = np.asarray(y, float)
    y = y[np.isfinite(y)]
    if y.size == 0:
        return lo_min, hi_min
    lo = max(min(lo_min, np.percentile(y, 2) - 0.1), -clip)
    hi = min(max(hi_min, np.percentile(y, 98) + 0.1), clip)
    return lo, hi


def clipped_scatter(ax, x, y, lims, **kw):
    """Scatter y within `lims`; points outside drawn as triangles at the edge."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    lo, hi = lims
    inside = (y >= lo) & (y <= hi)
    ax.scatter(x[inside], y[inside], **kw)
    kw2 = {k: v for k, v in kw.items() if k not in ("label", "marker")}
    if np.any(y < lo):
        ax.scatter(x[y < lo], np.full(np.sum(y < lo), lo), marker="v", **kw2)
    if np.any(y > hi):
        ax.scatter(x[y > hi], np.full(np.sum(y > hi), hi), marker="^", **kw2)


def no_data(ax, text="no data") -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="0.5")


def band(ax, lo=COMFORT_MIN_C, hi=COMFORT_MAX_C, label=None) -> None:
    """The run's comfort band (lo, hi) C shaded on a temperature axis."""
    label = f"comfort band {lo:g}–{hi:g} °C" if label is None else label
    ax.axhspan(lo, hi, color="#2ca02c", alpha=0.08, label=label)
    for v in (lo, hi):
        ax.axhline(v, color="#2ca02c", lw=0.8, ls=":")


def band_lines(ax, band_c=(COMFORT_MIN_C, COMFORT_MAX_C)) -> None:
    """The comfort band's edges as dashed lines on a temperature axis."""
    for v in band_c:
        ax.axhline(v, color="#1f3fbf", lw=1.0, ls="--")
    ax.text(1.0, band_c[1], " comfort band ", transform=ax.get_yaxis_transform(), ha="right", va="bottom",
            fontsize=8, color="#1f3fbf")

