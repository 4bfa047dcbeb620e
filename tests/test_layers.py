"""The layer contract (tests/layers.py) holds on the package, and it catches an upward or a hidden import."""
from __future__ import annotations

import shutil
from pathlib import Path

from tests import layers


def test_the_package_keeps_its_layers():
    assert layers.violations() == []


def _new_violations(repo: Path) -> list[str]:
    """What the contract reports in REPO beyond what it reports in the checkout (the edit's own lines)."""
    before = {line.split(":", 2)[2] for line in layers.violations()}
    return [line for line in layers.violations(repo) if line.split(":", 2)[2] not in before]


def _copy_sources(tmp_path: Path) -> Path:
    for folder in layers.SOURCE_DIRS.values():
        shutil.copytree(layers.REPO / folder, tmp_path / folder, ignore=shutil.ignore_patterns("__pycache__", "*.npz"))
    return tmp_path


def _violations_with(tmp_path: Path, path: str, addition: str) -> list[str]:
    """What the contract newly reports on a copy of the sources in tmp_path with `addition` appended to the file
    `path` (relative to the repository)."""
    repo = _copy_sources(tmp_path)
    edited = repo / path
    edited.write_text(edited.read_text() + addition)
    return _new_violations(repo)


def test_an_upward_import_breaks_the_contract(tmp_path):
    broken = _violations_with(tmp_path, "dhn/physics.py", "\nfrom dhn.engine.config import RunConfig  # noqa\n")
    assert len(broken) == 1 and "dhn.physics (layer 1) imports dhn.engine.config (layer 5" in broken[0]


def test_siblings_of_the_top_layers_stay_independent(tmp_path):
    broken = _violations_with(tmp_path, "dhn/gym/env.py", "\nimport dhn.report.figures  # noqa\n")
    assert len(broken) == 1 and "dhn.gym and dhn.report are independent" in broken[0]


def test_an_import_inside_a_function_is_refused(tmp_path):
    broken = _violations_with(tmp_path, "agents/bids.py",
                              "\n\ndef _late():\n    from dhn.physics import COMFORT_MIN_C  # noqa\n")
    assert len(broken) == 1 and "dhn.agents.bids imports dhn.physics inside a function" in broken[0]
