"""The yardstick table of finished `dhn simulate --controller fqi` run folders: every arm's saving against the
default, its share of the strict bound's saving and of the bound solved at its own comfort, its mean M and its
comfort, over the run's share window (days 40-80), each run and the mean +- sd over the runs.

    python experiments/yardstick_table.py runs/yardsticks/s0 runs/yardsticks/s1 runs/yardsticks/s2
    python experiments/yardstick_table.py --json runs/yardsticks/band
    (smallest run: one folder of `dhn simulate --controller fqi --days 1 --buildings 4`)

Prints a Markdown table (one row per arm and run, then one per arm with mean +- sd when there are several runs).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from dhn.records import SummaryFileError, read_summary

ARMS = ("default", "rule", "fqi", "lmpc", "mpc")
"""The arms of a summary that does not list its own (older runs)."""


class RunFolderError(Exception):
    """A run folder without a readable summary or without the bound's arms; the message names the file."""


def arm_measures(run: Path) -> dict[str, dict]:
    """{arm: {saving_pct, strict_share, matched_share, M, kh_per_building_day}} of one run folder."""
    sp = run / "summary.json"
    s = read_summary(run)
    b = s.get("bound")
    if not b or "arms" not in b:
        raise RunFolderError(f"{sp}: no key 'bound' with 'arms' (an fqi arbitrage run with the bound?)")
    arms = b["arms"]
    base = arms["default"]["cost_eur"]
    strict_saving = arms["bound"]["saving_eur"]
    out = {}
    info = s.get("information") or {}
    for name in [*(s.get("arms") or ARMS), "bound"]:
        a = arms.get(name)
        if a is None:
            continue
        i = info.get(name) or {}
        out[name] = {"saving_pct": 100.0 * a["saving_eur"] / base,
                     "strict_share": a["saving_eur"] / strict_saving if strict_saving else float("nan"),
                     "matched_share": a.get("share"), "M": a.get("metric_M_mean"),
                     "kh_per_building_day": a["kh_per_building_day"], "cost_eur": a["cost_eur"],
                     "information": f"{i['forecast']}, {i['states']}" if i else None}
    out["_run"] = {"seed": s["seed"], "heating": s.get("heating"), "band_c": s.get("band_c"),
                   "window": s.get("share_window_days"), "bound_solve_s": b.get("solve_s"),
                   "lp_solves": b.get("lp_solves"), "days_to_learn": s.get("days_to_learn"),
                   "wall_time_s": s.get("wall_time_s")}
    return out


def _fmt(v, spec: str) -> str:
    return "-" if v is None or (isinstance(v, float) and not np.isfinite(v)) else format(v, spec)


def table(runs: list[Path]) -> str:
    ms = [(r, arm_measures(r)) for r in runs]
    head = ("| arm | run | information (forecast, states) | saving vs default | share of strict bound | "
            "share of bound at its comfort | M | K h / building / day |\n"
            "| --- | --- | --- | --- | --- | --- | --- | --- |")
    lines = [head]
    names = list(dict.fromkeys(n for _, m in ms for n in m if n != "_run"))
    for name in names:
        vals = []
        for r, m in ms:
            if name not in m:
                continue
            a = m[name]
            vals.append(a)
            lines.append(f"| {name} | {r.name} (seed {m['_run']['seed']}) | {a['information'] or '-'} | "
                         f"{_fmt(a['saving_pct'], '.1f')} % | "
                         f"{_fmt(a['strict_share'], '.1%')} | {_fmt(a['matched_share'], '.1%')} | "
                         f"{_fmt(a['M'], '.2f')} | {_fmt(a['kh_per_building_day'], '.3f')} |")
        if len(vals) > 1:
            def ms_(k, scale=1.0, spec=".1f", vals=vals):
                v = np.array([np.nan if a[k] is None else a[k] * scale for a in vals], float)
                return f"{v.mean():{spec}} +- {v.std(ddof=1):{spec}}"
            lines.append(f"| **{name}** | mean +- sd of {len(vals)} | {vals[0]['information'] or '-'} | "
                         f"{ms_('saving_pct')} % | "
                         f"{ms_('strict_share', 100)} % | {ms_('matched_share', 100)} % | {ms_('M', 1, '.2f')} | "
                         f"{ms_('kh_per_building_day', 1, '.3f')} |")
    for r, m in ms:
        run = m["_run"]
        lines.append(f"\n{r.name}: seed {run['seed']}, heating {run['heating']}, band {run['band_c']}, window days "
                     f"{run['window']}, bound {run['lp_solves']} LPs in {_fmt(run['bound_solve_s'], '.0f')} s, "
                     f"days to learn {run['days_to_learn']}, run {_fmt(run['wall_time_s'], '.0f')} s")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", type=Path, nargs="+", help="run folders of `dhn simulate --controller fqi` (arbitrage)")
    ap.add_argument("--json", action="store_true", help="print the measures as JSON instead")
    a = ap.parse_args(argv)
    try:
        if a.json:
            print(json.dumps({str(r): arm_measures(r) for r in a.runs}, indent=1))
        else:
            print(table(a.runs))
    except (RunFolderError, SummaryFileError) as e:
        print(f"yardstick_table: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
