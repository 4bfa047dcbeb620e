"""report.md's forecast section (dhn.report.forecast_table): the realized forecast errors of a run beside the
configured error model, on the pure functions and on a real 2-day run folder through `dhn simulate` / `dhn report`."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from dhn.engine.config import RunConfig, resolve_world
from dhn.launch.cli import main as cli_main
from dhn.plant_sim.data import InputSeries, load_inputs
from dhn.plant_sim.forecast import realized_error_by_lead
from dhn.plant_sim.world import forecast_provider
from dhn.report.forecast_table import (
    SECTION_TITLE,
    RunWindow,
    errors_lines,
    forecast_errors,
    forecast_section,
    non_perfect_forecasts,
    recorded_data_dir,
    scored_steps,
)
from tests.paths import REAL_DATA


@pytest.fixture(scope="module")
def inputs() -> InputSeries:
    if not (REAL_DATA / "weather_2014.csv").exists():
        pytest.skip("shared/data/belgium-2014 is not beside the checkout")
    return load_inputs(REAL_DATA)


def summary_of(forecast: str, days: int, start: str = "2014-01-01", seed: int = 0) -> dict:
    """The summary.json keys the section reads: a learner with `forecast` and a perfect-foresight yardstick."""
    return {"information": {"fqi": {"forecast": forecast}, "mpc": {"forecast": "perfect"}},
            "seed": seed, "start": start, "days": days}


def test_perfect_runs_have_no_section(tmp_path):
    summary = summary_of("perfect", 2)
    assert non_perfect_forecasts(summary) == {}
    assert forecast_section(summary, tmp_path) == []
    assert forecast_section({"start": "2014-01-01", "days": 2}, tmp_path) == []   # before `information`


def test_realized_error_grows_with_lead_and_matches_the_model(inputs):
    (errors,) = forecast_errors(summary_of("realistic:high", 60), inputs)
    assert errors.label == "realistic:high" and errors.arms == ("fqi",)
    assert errors.issued == errors.realized["issues"] == 60 * 4
    real, conf = errors.realized["outdoor_c"]["rms"], errors.configured["outdoor_c"]["rms"]
    assert real[-1] > 1.3 * real[0]
    for r, c in zip(real, conf):
        assert r == pytest.approx(c, rel=0.15)
    wind = errors.realized["wind_m_s"]["rms"]
    assert wind[-1] > 1.3 * wind[0]


def test_only_the_runs_issues_are_scored(inputs):
    (two_days,) = forecast_errors(summary_of("realistic:high", 2), inputs)
    assert two_days.issued == two_days.realized["issues"] == 8
    last_day = inputs.start.toordinal() + inputs.n_days - 1
    start = type(inputs.start).fromordinal(last_day - 2).isoformat()    # days n-3, n-2 of the data
    (at_end,) = forecast_errors(summary_of("realistic:high", 2, start=start), inputs)
    assert at_end.issued == 8 and at_end.realized["issues"] == 5     # 48 h from day n-2 06:00 leave the data


def test_provider_is_the_engines(inputs):
    cfg = RunConfig(controller="rule", objective="arbitrage", days=3, start=inputs.start, out=Path("unused"),
                    seed=3, forecast="realistic:medium")
    provider = forecast_provider(resolve_world(cfg), inputs, cfg.seed)
    first, end, issued = scored_steps(provider, RunWindow(0, 3 * inputs.steps_per_day))
    expected = realized_error_by_lead(provider, first_step=first, end_step=end)
    (errors,) = forecast_errors(summary_of("realistic:medium", 3, seed=3), inputs)
    assert errors.realized == expected and issued == 12
    (other_seed,) = forecast_errors(summary_of("realistic:medium", 3, seed=4), inputs)
    assert other_seed.realized["outdoor_c"] != expected["outdoor_c"]


def test_persistence_has_no_configured_model(inputs):
    (errors,) = forecast_errors(summary_of("persistence", 3), inputs)
    text = "\n".join(errors_lines(errors, 0))
    assert "no model" in text and errors.realized["outdoor_c"]["rms"][0] is not None


def test_where_the_data_is_recorded():
    assert recorded_data_dir({"data_dir": "/some/dir"}) == (True, Path("/some/dir"))
    assert recorded_data_dir({"data_dir": None}) == (True, None)
    assert recorded_data_dir({"data_source": "embedded default (weather: ...)"}) == (True, None)
    assert recorded_data_dir({"data_source": "belgium-2014 data in /x (wind: ...)"}) == (False, None)


def test_report_of_a_realistic_run(tmp_path, capsys, inputs):
    run = tmp_path / "run"
    assert cli_main(["simulate", "--controller", "rule", "--days", "2", "--buildings", "4", "--forecast",
                     "realistic:high", "--data", str(REAL_DATA), "--out", str(run), "--quiet"]) == 0
    summary = json.loads((run / "summary.json").read_text())
    assert summary["data_dir"] == str(REAL_DATA.resolve())
    assert cli_main(["report", str(run)]) == 0
    md = (run / "report.md").read_text()
    assert SECTION_TITLE in md and "`realistic:high` (arms rule)" in md and "8 of the 8 forecasts" in md
    assert md.count("| 36–48 h |") == 3

    old = tmp_path / "old"     # a run from before `data_dir`: the section says how to get it
    shutil.copytree(run, old)
    del summary["data_dir"]
    (old / "summary.json").write_text(json.dumps(summary))
    assert cli_main(["report", str(old)]) == 0
    md = (old / "report.md").read_text()
    assert SECTION_TITLE in md and "--data DIR" in md and "| 36–48 h |" not in md
    assert cli_main(["report", str(old), "--data", str(REAL_DATA)]) == 0
    assert (old / "report.md").read_text().count("| 36–48 h |") == 3

    for entry in summary["information"].values():       # what a perfect-forecast run records
        entry["forecast"] = "perfect"
    (old / "summary.json").write_text(json.dumps(summary))
    assert cli_main(["report", str(old)]) == 0
    assert SECTION_TITLE not in (old / "report.md").read_text()
    capsys.readouterr()
