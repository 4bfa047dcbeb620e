"""`--data DIR` takes its wind from demandlib's DWD test reference year: without demandlib it ends with one
line that names the TRY file and the wind series, not a hint to give the --data it was given."""
from __future__ import annotations

import importlib.util

import pytest

from dhn.plant_sim import data
from tests.paths import REAL_DATA


def test_data_dir_without_demandlib_names_the_wind(monkeypatch) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(data.importlib.util, "find_spec",
                        lambda name, *a: None if name == "demandlib" else real(name, *a))
    data._load_dir.cache_clear()
    with pytest.raises(data.DataError) as e:
        data.load_inputs(REAL_DATA)
    data._load_dir.cache_clear()
    msg = str(e.value)
    assert "\n" not in msg and data.TRY_FILE in msg and "wind series" in msg and "--data" not in msg
    with pytest.raises(data.DataError, match="embedded default weather"):
        data.try_path()
