"""Digests of a run folder's results, to show a refactoring left them identical to the last bit.

``python bench/identity.py digest RUN_DIR`` prints a JSON object of SHA-256 digests: one per array of every
``*.npz`` (its dtype, shape and bytes), one for ``daily.csv``, and one per key of ``summary.json`` without
its wall-clock fields (wall times, cycle times, fit and solve times, the swarm's own section). ``python
bench/identity.py check RUN_DIR DIGESTS.json [--name NAME] [--allow-new]`` compares a run with stored
digests and exits 1 on any difference, naming it; with ``--allow-new``, results the reference did not have
(a new summary key, a new array) are listed but allowed. The runs are in docs/RESULTS.md ("Regenerating everything").
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

WALL_CLOCK = ("wall_time_s", "startup_s", "cycle_ms", "fit_s", "solve_s", "time_s", "timing", "wall", "swarm")
"""Summary keys (by substring) that time the run rather than describe its results."""


def _strip(o):
    if isinstance(o, dict):
        return {k: _strip(v) for k, v in o.items() if not any(w in k for w in WALL_CLOCK)}
    if isinstance(o, list):
        return [_strip(v) for v in o]
    return o


def _sha(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def digest(run_dir: Path) -> dict[str, str]:
    """The digests of one run folder's results (see the module doc)."""
    out: dict[str, str] = {}
    summary = _strip(json.loads((run_dir / "summary.json").read_text()))
    for key, value in summary.items():
        out[f"summary.json:{key}"] = _sha(json.dumps(value, sort_keys=True).encode())
    if (run_dir / "daily.csv").exists():
        out["daily.csv"] = _sha((run_dir / "daily.csv").read_bytes())
    for path in sorted(run_dir.glob("*.npz")):
        with np.load(path, allow_pickle=False) as z:
            for key in sorted(z.files):
                if any(w in key for w in WALL_CLOCK):
                    continue
                a = z[key]
                out[f"{path.name}:{key}"] = _sha(f"{a.dtype.str}{a.shape}".encode() + a.tobytes())
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("digest", help="print a run folder's digests as JSON")
    d.add_argument("run_dir", type=Path)
    c = sub.add_parser("check", help="compare a run folder with stored digests")
    c.add_argument("run_dir", type=Path)
    c.add_argument("digests", type=Path, help="a reference file (bench/results/reference_digests.json) or the "
                   "output of `identity.py digest`")
    c.add_argument("--name", default=None, help="the entry of DIGESTS.json to compare with (default: the only one)")
    c.add_argument("--allow-new", action="store_true", help="results the reference did not record are allowed")
    a = ap.parse_args(argv)
    got = digest(a.run_dir)
    if a.cmd == "digest":
        print(json.dumps(got, indent=1, sort_keys=True))
        return 0
    doc = json.loads(a.digests.read_text())
    if "runs" in doc:                       # a reference file: {"runs": {name: {"command", "digests"}}}
        name = a.name or next(iter(doc["runs"]))
        if name not in doc["runs"]:
            raise SystemExit(f"identity: {a.digests}: no run {name!r} (has {', '.join(doc['runs'])})")
        want = doc["runs"][name]["digests"]
    else:                                   # the output of `identity.py digest` for one run folder
        name, want = a.digests.name, doc
    new = sorted(k for k in got if k not in want)
    bad = sorted(k for k in set(want) | set(got) if want.get(k) != got.get(k) and not (a.allow_new and k in new))
    for k in new if a.allow_new else []:
        print(f"{a.run_dir}: {k}: new (allowed)")
    for k in bad:
        print(f"{a.run_dir}: {k}: {'missing' if k not in got else 'new' if k not in want else 'differs'}")
    print(f"{name}: {'identical' if not bad else f'{len(bad)} difference(s)'} ({len(want)} digests)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
