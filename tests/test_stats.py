"""Wilson score intervals and aggregates against values checked by hand and from the literature."""

from __future__ import annotations

import math

import pytest

from cavlc.experiments.stats import Z95, mean, rate, spread, wilson_interval


def closed_form(k: int, n: int, z: float = Z95) -> tuple[float, float]:
    """Wilson (1927), written out independently: (p + z²/2n ± z sqrt(p(1-p)/n + z²/4n²)) / (1 + z²/n)."""
    p = k / n
    denominator = 1 + z**2 / n
    centre = p + z**2 / (2 * n)
    spread = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2))
    return (centre - spread) / denominator, (centre + spread) / denominator


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [
        (0, 10, 0.0, 0.2775),  # hand-checked: z²/n = 0.38415, hi = 0.38415 / 1.38415
        (5, 10, 0.2366, 0.7634),
        (10, 10, 0.7225, 1.0),
        (81, 263, 0.2553, 0.3662),  # Newcombe (1998), Stat. Med. 17:857, example (c)
        (15, 148, 0.0624, 0.1605),  # Newcombe (1998), example (b)
    ],
)
def test_known_values(k: int, n: int, lo: float, hi: float) -> None:
    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=5e-5)
    assert got == pytest.approx(closed_form(k, n), abs=1e-12)


def test_bounds_and_empty() -> None:
    assert wilson_interval(0, 0) == (0.0, 1.0)
    assert wilson_interval(0, 1)[0] == 0.0 and wilson_interval(1, 1)[1] == 1.0
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(3, 2)


def test_rate_ignores_nulls_and_mean_uses_sample_std() -> None:
    r = rate([True, False, None, True])
    assert (r.successes, r.n, r.rate) == (2, 3, pytest.approx(2 / 3))
    m = mean([1.0, 2.0, 3.0, None])
    assert (m.mean, m.std, m.n) == (2.0, 1.0, 3)
    assert mean([]).mean is None and mean([4.0]).std is None


def test_spread_is_the_median_and_95th_percentile_of_the_known_values() -> None:
    """Linear interpolation between order statistics: of 1..21 the median is 11 and the 95th percentile 20."""
    got = spread([float(x) for x in range(21, 0, -1)] + [None, math.nan])
    assert (got.p50, got.p95, got.n) == (11.0, 20.0, 21)
    assert spread([2.0]).p95 == 2.0 and spread([None]).n == 0 and spread([]).p50 is None
