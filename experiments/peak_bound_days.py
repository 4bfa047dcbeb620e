"""The peak bound (aggregator.bound.peak_day, via engine.yardsticks.peak_bound_days) of every day of a peak run,
from the default controller's midnight states, written as JSON for `peak_runs.py summarize`: per day the value
(the least peak found), its gap to the Lagrangian lower bound and the column-generation rounds.

    nice -n 10 python experiments/peak_bound_days.py --seed 0 --days 80 --out runs/peak/bound_s0.json
    python experiments/peak_bound_days.py --days 1 --buildings 4 --out /tmp/bound_s0.json     (smallest run)
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import json
import sys
import time
from pathlib import Path

import numpy as np

from dhn.clock import QUARTERS_PER_DAY
from dhn.engine.config import RunConfig
from dhn.engine.inprocess import run_arm
from dhn.engine.simulate import make_plant, prepare
from dhn.engine.yardsticks import MidnightStates, peak_bound_days

REAL_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "belgium-2014"
"""The Belgian 2014 data beside the checkout (--data default)."""


def _nulls(a: np.ndarray) -> list[float | None]:
    """The array as a JSON list, nan as null."""
    return [None if np.isnan(v) else float(v) for v in a]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=REAL_DATA, help=f"the run's data folder (default {REAL_DATA})")
    ap.add_argument("--start", type=dt.date.fromisoformat, default=dt.date(2014, 1, 1))
    ap.add_argument("--days", type=int, default=80)
    ap.add_argument("--buildings", type=int, default=None, help="buildings in the 4-street layout (default 100)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--from-day", type=int, default=0, help="solve the bound of days FROM_DAY.. only (null before)")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    cfg = RunConfig(controller="fqi", objective="peak", days=a.days, start=a.start, out=a.out.parent, seed=a.seed,
                    data=a.data, buildings=a.buildings)
    inputs, scenario, start_row = prepare(cfg)
    plant = make_plant(cfg, scenario, inputs, start_row)
    ctl = MidnightStates(plant)
    t0 = time.monotonic()
    base = run_arm(plant, ctl, a.days, cfg.dispatch_dt_s)
    t_default = time.monotonic() - t0
    f = a.from_day
    tail_arm = dataclasses.replace(base, pipe_loss_kwh=np.asarray(base.pipe_loss_kwh)[f * QUARTERS_PER_DAY:])
    pb = peak_bound_days(make_plant(cfg, scenario, inputs, start_row), inputs,
                         start_row + f * QUARTERS_PER_DAY, a.days - f, np.stack(ctl.states)[f:], cfg.band_c, tail_arm)
    pad = np.full(f, np.nan)
    peaks, gaps = np.r_[pad, pb.value_kw], np.r_[pad, pb.gap_kw]
    default_peak = np.asarray(base.chp_kw, float).reshape(a.days, QUARTERS_PER_DAY).max(axis=1)
    doc = {"schema": 1, "seed": a.seed, "start": a.start.isoformat(), "days": a.days,
           "bound_peak_kw": _nulls(peaks), "bound_peak_gap_kw": _nulls(gaps),
           "bound_rounds": [None] * f + pb.iterations.tolist(),
           "default_peak_kw": [float(p) for p in default_peak],
           "solve_s": pb.solve_s, "default_s": t_default}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(doc))
    print(json.dumps({"out": str(a.out), "mean_bound_peak_kw": float(np.nanmean(peaks)),
                      "mean_default_peak_kw": float(default_peak.mean()),
                      "max_gap_kw": float(np.nanmax(gaps)), "solve_s": round(pb.solve_s, 1)}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
