"""Argument types shared by every dhn command (argparse `type=` callables: a clear message on bad input)."""
from __future__ import annotations

import argparse
import datetime as dt


def date_arg(s: str) -> dt.date:
    """`YYYY-MM-DD`."""
    try:
        return dt.date.fromisoformat(s)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected YYYY-MM-DD, got {s!r}") from None


def band_arg(s: str) -> tuple[float, float]:
    """`--band LO,HI`: a comfort band in C with LO < HI."""
    try:
        lo, hi = (float(v) for v in s.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected LO,HI in C, got {s!r}") from None
    if not lo < hi:
        raise argparse.ArgumentTypeError(f"expected LO < HI, got {s!r}")
    return lo, hi
