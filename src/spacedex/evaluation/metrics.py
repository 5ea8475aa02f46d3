"""Success rates with 95% Wilson intervals, and paired tests between methods.

Wilson score interval (scipy's ``binomtest(...).proportion_ci(method="wilson")``): unlike the
normal approximation it stays inside [0, 1] and is sensible at 0/n and n/n, which small
per-category samples (25 trials) hit. Paired comparison on the same trials: McNemar's exact test
(a two-sided binomial test on the discordant pairs: trials one method solved and the other did
not) and a paired bootstrap interval of the difference in success rate.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
from scipy import stats

from spacedex.errors import InputError

CONFIDENCE = 0.95


@dataclasses.dataclass(frozen=True)
class Rate:
    successes: int
    trials: int
    low: float
    high: float

    @property
    def rate(self) -> float:
        return self.successes / self.trials if self.trials else float("nan")

    def to_dict(self) -> dict[str, Any]:
        return {
            "successes": self.successes,
            "trials": self.trials,
            "rate": self.rate,
            "ci95": [self.low, self.high],
        }

    def fmt(self) -> str:
        """ "63.0 [53.2, 71.8]" (percent), or "--" with no trials."""
        if not self.trials:
            return "--"
        return f"{100 * self.rate:.1f} [{100 * self.low:.1f}, {100 * self.high:.1f}]"


def wilson_interval(
    successes: int, trials: int, confidence: float = CONFIDENCE
) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion; (0, 1) when there are no trials."""
    if not (isinstance(successes, int | np.integer) and isinstance(trials, int | np.integer)):
        raise InputError(f"successes={successes!r} and trials={trials!r} must be integers")
    if trials < 0 or not 0 <= successes <= max(trials, 0):
        raise InputError(f"need 0 <= successes <= trials, got {successes}/{trials}")
    if trials == 0:
        return 0.0, 1.0
    ci = stats.binomtest(int(successes), int(trials)).proportion_ci(
        confidence_level=confidence, method="wilson"
    )
    return float(ci.low), float(ci.high)


def rate(outcomes: Iterable[bool]) -> Rate:
    o = [bool(x) for x in outcomes]
    k, n = sum(o), len(o)
    lo, hi = wilson_interval(k, n)
    return Rate(k, n, lo, hi)


@dataclasses.dataclass(frozen=True)
class PairedTest:
    n: int
    a_only: int  # trials A solved and B did not
    b_only: int
    difference: float  # rate(B) - rate(A)
    p_value: float  # McNemar exact, two-sided
    ci95: tuple[float, float]  # paired bootstrap of the difference

    @property
    def significant(self) -> bool:
        return self.p_value < 1 - CONFIDENCE

    def to_dict(self) -> dict[str, Any]:
        return {
            **dataclasses.asdict(self),
            "ci95": list(self.ci95),
            "significant": self.significant,
        }


def mcnemar_exact(a: Sequence[bool], b: Sequence[bool]) -> tuple[int, int, float]:
    """(A-only, B-only, two-sided exact p) on paired outcomes; p = 1 with no discordant pair."""
    if len(a) != len(b):
        raise InputError(f"paired outcomes differ in length: {len(a)} vs {len(b)}")
    a_only = sum(1 for x, y in zip(a, b, strict=True) if x and not y)
    b_only = sum(1 for x, y in zip(a, b, strict=True) if y and not x)
    n = a_only + b_only
    p = 1.0 if n == 0 else float(stats.binomtest(a_only, n, 0.5).pvalue)
    return a_only, b_only, min(p, 1.0)


def paired_bootstrap(
    a: Sequence[Any], b: Sequence[Any], n_resamples: int = 10_000, seed: int = 0
) -> tuple[float, float]:
    """95% percentile interval of rate(B) - rate(A), resampling trials (pairs kept together).
    Outcomes (n_trials,), or (n_seeds, n_trials) for one scene at several sampling seeds: the
    scenes are resampled with all their seeds together, since a scene's seeds are not
    independent trials."""
    x = np.asarray(a, dtype=float)
    y = np.asarray(b, dtype=float)
    if x.shape != y.shape or x.size == 0 or x.ndim not in (1, 2):
        raise InputError(
            f"paired outcomes must be equal-shaped, non-empty, (trials,) or (seeds, trials): "
            f"{x.shape} vs {y.shape}"
        )
    n = x.shape[-1]
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(n_resamples, n))
    # (resamples, trials), or (seeds, resamples, trials) averaged over seeds and trials.
    d = (y[..., idx] - x[..., idx]).mean(axis=1 if x.ndim == 1 else (0, 2))
    lo, hi = np.quantile(d, [(1 - CONFIDENCE) / 2, 1 - (1 - CONFIDENCE) / 2])
    return float(lo), float(hi)


def paired_test(a: Sequence[bool], b: Sequence[bool]) -> PairedTest:
    return _paired(a, b, paired_bootstrap(a, b))


def pooled_paired_test(a: Sequence[Sequence[bool]], b: Sequence[Sequence[bool]]) -> PairedTest:
    """``paired_test`` over several sampling seeds, ``a[k][i]`` the outcome of trial i at seed
    k: McNemar's test on all seeds' pairs together (as if independent), the interval from
    resampling the trials with their seeds together."""
    if len(a) != len(b) or not a:
        raise InputError(f"pooled outcomes need the same seeds for both: {len(a)} vs {len(b)}")
    flat_a = [bool(x) for row in a for x in row]
    flat_b = [bool(x) for row in b for x in row]
    return _paired(flat_a, flat_b, paired_bootstrap(a, b))


def _paired(a: Sequence[bool], b: Sequence[bool], ci95: tuple[float, float]) -> PairedTest:
    a_only, b_only, p = mcnemar_exact(a, b)
    diff = (sum(map(bool, b)) - sum(map(bool, a))) / len(a)
    return PairedTest(len(a), a_only, b_only, diff, p, ci95)


def group_rates(records: Sequence[dict], key: str, order: Sequence[Any]) -> dict[Any, Rate]:
    return {v: rate(r["success"] for r in records if r.get(key) == v) for v in order}


def mean_or_nan(values: Iterable[float]) -> float:
    v = [float(x) for x in values]
    return sum(v) / len(v) if v else math.nan


def trial_coverage(runs: Sequence[Sequence[bool]]) -> dict[str, int]:
    """Several runs of the same trials (``runs[r][t]``): how many trials succeed in every run,
    in at least one, and in none. A gap between the two first is the runs' spread (sampling,
    training), not what the methods can reach."""
    grid = np.asarray(runs, dtype=bool)
    if grid.ndim != 2 or grid.shape[0] < 1:
        raise InputError(f"coverage needs runs x trials outcomes, got shape {grid.shape}")
    return {
        "runs": int(grid.shape[0]),
        "trials": int(grid.shape[1]),
        "every_run": int(grid.all(axis=0).sum()),
        "some_run": int(grid.any(axis=0).sum()),
        "no_run": int((~grid.any(axis=0)).sum()),
    }


def coverage_line(c: dict[str, int]) -> str:
    """:func:`trial_coverage` as one sentence of a report."""
    return (
        f"Across all {c['runs']} runs: {c['every_run']} of {c['trials']} trials succeed in every "
        f"run, {c['some_run']} in at least one, {c['no_run']} in none."
    )
