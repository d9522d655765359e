import numpy as np
import pytest

from cards.stats import bootstrap_success, composite, retention_ratio, summarize, t_critical, t_interval


def test_composite_hand_computed():
    # (90 + 80 + 70 + 1.5*60 + 2*50 + 2.5*40) / 9 = (240 + 90 + 100 + 100) / 9 = 530 / 9
    assert composite([90, 80, 70, 60, 50, 40]) == pytest.approx(530 / 9)
    # all 100 % → 100; weights sum to 9
    assert composite([100] * 6) == pytest.approx(100.0)
    # only S.16 counts: 2.5 * 100 / 9
    assert composite([0, 0, 0, 0, 0, 100]) == pytest.approx(250 / 9)


def test_composite_vectorised_and_shape_check():
    arr = np.array([[90, 80, 70, 60, 50, 40], [100] * 6])
    np.testing.assert_allclose(composite(arr), [530 / 9, 100.0])
    with pytest.raises(ValueError):
        composite([1, 2, 3])


def test_retention_ratio_is_s16_over_s04():
    assert retention_ratio(np.array([90, 80, 70, 60, 50, 35])) == pytest.approx(0.5)
    assert np.isnan(retention_ratio(np.array([90, 80, 0, 60, 50, 35])))


def test_t_interval_hand_computed():
    # values 1, 2, 3: mean 2, sd 1, t_{0.975,2} = 4.3027, half = 4.3027 / sqrt(3) = 2.48417
    lo, hi = t_interval([1.0, 2.0, 3.0])
    assert (lo, hi) == pytest.approx((2 - 2.48417, 2 + 2.48417), abs=1e-4)
    assert t_interval([5.0]) is None
    assert t_critical(1) == pytest.approx(12.7062)
    assert t_critical(1000) == pytest.approx(1.962, abs=0.002)


def test_bootstrap_is_deterministic_and_degenerate_when_certain():
    k = np.array([[100, 100, 100, 100, 100, 0]])
    n = np.full((1, 6), 100)
    draws = bootstrap_success(k, n, resamples=50, seed=3)
    assert draws.shape == (50, 1, 6)
    assert (draws[..., :5] == 100).all() and (draws[..., 5] == 0).all()  # p = 1 and p = 0 never vary
    a = summarize(np.array([[90, 80, 70, 60, 50, 40]]), np.full((1, 6), 100), seed=7)
    b = summarize(np.array([[90, 80, 70, 60, 50, 40]]), np.full((1, 6), 100), seed=7)
    assert a == b
    lo, hi = a["bootstrap_ci"]
    assert lo < 530 / 9 < hi and hi - lo < 10


def test_summarize_mean_over_seeds():
    k = np.array([[90, 80, 70, 60, 50, 40], [100] * 6])
    out = summarize(k, np.full((2, 6), 100))
    assert out["per_seed"] == pytest.approx([530 / 9, 100.0])
    assert out["mean"] == pytest.approx((530 / 9 + 100) / 2)
    assert out["t_ci"] is not None
