"""The statistics every summary uses: mean, sample std and Student-t intervals.

Over 2-9 runs (seeds, bodies) the population std understates the spread, so every std here is
the sample std (ddof=1), and every interval is the two-sided 95% t-interval of a mean,

    mean ± t_{0.975, n-1} * s / sqrt(n),

with the quantile from scipy's t-distribution. A paired difference is the interval of the mean
of per-pair differences (the same seed, or the same body and seed, of two methods).
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import NamedTuple

import numpy as np
from scipy import stats as _scipy_stats


class Interval(NamedTuple):
    mean: float
    low: float
    high: float


def sample_std(values) -> float:
    """Return the sample std (ddof=1) of ``values``; 0 for one value."""
    v = np.asarray(values, dtype=np.float64)
    return float(v.std(ddof=1)) if v.size > 1 else 0.0


def t_quantile(dof: int, level: float = 0.95) -> float:
    """Return Student's t quantile of a two-sided ``level`` interval with ``dof`` degrees."""
    return float(_scipy_stats.t.ppf(0.5 + level / 2, dof))


def interval95(values) -> Interval:
    """Return (mean, low, high): the mean of ``values`` and its 95% t-interval (nan for n < 2)."""
    v = np.asarray(values, dtype=np.float64)
    m = float(v.mean())
    if v.size < 2:
        return Interval(m, math.nan, math.nan)
    half = t_quantile(v.size - 1) * v.std(ddof=1) / math.sqrt(v.size)
    return Interval(m, float(m - half), float(m + half))


def paired_interval95(a: dict, b: dict, min_pairs: int = 2) -> tuple[Interval, int] | None:
    """Return the 95% interval of mean(a[k] - b[k]) over the keys both have, and their count.

    ``a`` and ``b`` map a pairing key (a seed; a (body, seed)) to a value. None for fewer than
    ``min_pairs`` pairs (with ``min_pairs=1``, one pair gives its difference and nan bounds).
    """
    keys = sorted(set(a) & set(b))
    if len(keys) < max(min_pairs, 1):
        return None
    return interval95([a[k] - b[k] for k in keys]), len(keys)


def mean_std(values) -> dict | None:
    """Return {mean, std (sample), n} of the finite values, or None where there are none."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    if not x.size:
        return None
    return {"mean": float(x.mean()), "std": sample_std(x), "n": int(x.size)}


def write_summary(out, summary: dict, md: str, stem: str = "summary") -> None:
    """Write OUT/<stem>.json and OUT/<stem>.md, and print the table."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / f"{stem}.json").write_text(json.dumps(summary, indent=1) + "\n")
    (out / f"{stem}.md").write_text(md)
    print(md)
