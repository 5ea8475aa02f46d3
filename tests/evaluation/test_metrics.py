import math

import numpy as np
import pytest

from spacedex.errors import InputError
from spacedex.evaluation.metrics import (
    mcnemar_exact,
    paired_bootstrap,
    paired_test,
    pooled_paired_test,
    rate,
    wilson_interval,
)


def _wilson_closed_form(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    p = k / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return centre - half, centre + half


@pytest.mark.parametrize(
    ("k", "n", "expected"),
    [
        (63, 100, (0.5322, 0.7182)),  # SpaceDex's 63/100
        (39, 100, (0.3002, 0.4880)),  # DexGraspVLA's 39/100
        (0, 10, (0.0, 0.2775)),
        (10, 10, (0.7225, 1.0)),
        (12, 25, (0.3000, 0.6650)),  # 48 % of 25 cuboids
    ],
)
def test_wilson_known_values(k, n, expected):
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(expected[0], abs=5e-4)
    assert hi == pytest.approx(expected[1], abs=5e-4)
    cl, ch = _wilson_closed_form(k, n)
    assert (lo, hi) == pytest.approx((max(cl, 0.0), min(ch, 1.0)), abs=1e-9)


def test_wilson_edge_cases_and_errors():
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(InputError, match="successes <= trials"):
        wilson_interval(5, 3)
    with pytest.raises(InputError, match="integers"):
        wilson_interval(0.5, 3)
    r = rate([True, False, True, True])
    assert (r.successes, r.trials, r.rate) == (3, 4, 0.75)
    assert r.fmt().startswith("75.0 [")


def test_mcnemar_exact_on_constructed_pairs():
    # 20 paired trials: 6 both succeed, 5 both fail, A-only 1, B-only 8.
    a = [True] * 6 + [False] * 5 + [True] * 1 + [False] * 8
    b = [True] * 6 + [False] * 5 + [False] * 1 + [True] * 8
    a_only, b_only, p = mcnemar_exact(a, b)
    assert (a_only, b_only) == (1, 8)
    assert p == pytest.approx(2 * (1 + 9) / 2**9)  # two-sided binomial, n = 9 discordant
    t = paired_test(a, b)
    assert t.difference == pytest.approx(7 / 20)
    assert t.significant
    lo, hi = t.ci95
    assert lo < t.difference < hi and lo > 0


def test_mcnemar_no_discordant_pairs_and_symmetry():
    same = [True, False, True]
    assert mcnemar_exact(same, same) == (0, 0, 1.0)
    a, b = [True, True, False, False], [False, True, True, True]
    assert mcnemar_exact(a, b)[2] == pytest.approx(mcnemar_exact(b, a)[2])
    assert not paired_test(a, b).significant
    with pytest.raises(InputError, match="differ in length"):
        mcnemar_exact([True], [True, False])


def test_paired_bootstrap_deterministic():
    a = [True, False] * 10
    b = [True, True] * 10
    assert paired_bootstrap(a, b, seed=3) == paired_bootstrap(a, b, seed=3)
    lo, hi = paired_bootstrap(a, b)
    assert 0.2 < lo <= 0.5 <= hi < 0.8


def test_the_bootstrap_over_seeds_resamples_scenes_with_their_seeds():
    rng = np.random.default_rng(0)
    a = rng.random((2, 60)) < 0.4
    b = rng.random((2, 60)) < 0.6
    # One seed twice is the same scenes twice: the interval of one seed, resampled alike.
    assert paired_bootstrap(np.stack([a[0], a[0]]), np.stack([b[0], b[0]])) == paired_bootstrap(
        a[0], b[0]
    )
    lo, hi = paired_bootstrap(a, b)
    diff = b.mean() - a.mean()
    assert lo < diff < hi
    # Each scene's seeds kept together: a scene that flips at both seeds moves the mean
    # twice, so the interval is wider than resampling the 120 pairs as if independent.
    same = np.stack([a[0], a[0]]), np.stack([b[0], b[0]])
    lo2, hi2 = paired_bootstrap(*same)
    flat_lo, flat_hi = paired_bootstrap(same[0].ravel(), same[1].ravel())
    assert hi2 - lo2 > 1.2 * (flat_hi - flat_lo)
    with pytest.raises(InputError, match=r"\(seeds, trials\)"):
        paired_bootstrap(a, b[:, :10])


def test_the_pooled_test_counts_every_pair_and_names_unpaired_seeds():
    a = [[True, True, False, False], [True, False, False, False]]
    b = [[True, False, True, True], [False, True, True, False]]
    t = pooled_paired_test(a, b)
    assert (t.n, t.a_only, t.b_only) == (8, 2, 4)
    assert t.difference == pytest.approx((5 - 3) / 8)
    assert t.p_value == mcnemar_exact(sum(a, []), sum(b, []))[2]
    with pytest.raises(InputError, match="same seeds"):
        pooled_paired_test(a, b[:1])


def test_trial_coverage_counts_trials_won_in_every_some_and_no_run() -> None:
    from spacedex.evaluation.metrics import coverage_line, trial_coverage

    runs = [[True, True, False, False, True], [True, False, False, True, False]]
    c = trial_coverage(runs)
    assert c == {"runs": 2, "trials": 5, "every_run": 1, "some_run": 4, "no_run": 1}
    assert coverage_line(c) == (
        "Across all 2 runs: 1 of 5 trials succeed in every run, 4 in at least one, 1 in none."
    )
    assert trial_coverage([runs[0]])["every_run"] == trial_coverage([runs[0]])["some_run"] == 3
    with pytest.raises(InputError, match="runs x trials"):
        trial_coverage([True, False])
