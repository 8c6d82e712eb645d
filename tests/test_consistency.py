"""Data bounds (fitting/consistency.py): the least worst-case relative error of a monotone law."""

import numpy as np
import pytest

import cyclerail as cr
from cyclerail.fitting import calibrate as cal
from cyclerail.fitting import consistency as cons


def _bisect_optimum(keys, y, iters=200):
    """Independent check: the least ε for which a non-decreasing f with |f − y| ≤ ε·y exists.
    For a given ε the smallest candidate is f_i = max_{j ⪯ i} y_j (1 − ε) (non-decreasing by
    construction); ε is feasible iff it stays ≤ y_i (1 + ε) everywhere."""
    x = np.asarray(keys, float).reshape(len(y), -1)
    below = np.all(x[:, None, :] <= x[None, :, :], axis=-1)  # below[j, i]: j ⪯ i
    lo, hi = 0.0, 1.0
    for _ in range(iters):
        eps = 0.5 * (lo + hi)
        f = np.max(np.where(below, (y * (1 - eps))[:, None], -np.inf), axis=0)
        lo, hi = (lo, eps) if np.all(f <= y * (1 + eps) * (1 + 1e-15)) else (eps, hi)
    return 100 * hi


def test_chain_by_hand():
    # y = 1, 3, 2 on a chain: the pair (3, 2) sets it, (3 − 2)/(3 + 2) = 20 %, both fitted at 2.4
    b = cons.monotone_relative_bound([0.0, 1.0, 2.0], np.array([1.0, 3.0, 2.0]))
    assert b.percent == pytest.approx(20.0, rel=1e-12)
    assert b.pair == (1, 2)
    assert b.value == pytest.approx(2.4, rel=1e-12)
    f = np.array([1.0, 2.4, 2.4])  # the optimum: non-decreasing and 20 % off at both pair points
    assert np.max(np.abs(f - [1, 3, 2]) / [1, 3, 2]) == pytest.approx(0.2, rel=1e-12)


def test_monotone_data_and_incomparable_points_give_zero():
    assert cons.monotone_relative_bound([0, 1, 2, 3], np.array([1.0, 1.0, 2.0, 5.0])).percent == 0.0
    # (0, 1) and (1, 0) are not ordered: a higher value at the first constrains nothing
    b = cons.monotone_relative_bound([[0.0, 1.0], [1.0, 0.0]], np.array([2.0, 1.0]))
    assert b.percent == 0.0 and b.pair is None


@pytest.mark.parametrize("seed", range(6))
def test_pair_formula_is_the_optimum_on_a_partial_order(seed):
    rng = np.random.default_rng(seed)
    n = 25
    keys = rng.integers(0, 5, size=(n, 2)).astype(float)  # ties and incomparable pairs included
    y = rng.uniform(0.5, 2.0, n)
    b = cons.monotone_relative_bound(keys, y)
    assert b.percent == pytest.approx(_bisect_optimum(keys, y), abs=1e-9)


def test_bad_input_is_refused():
    with pytest.raises(ValueError, match="positive"):
        cons.monotone_relative_bound([0, 1], np.array([1.0, 0.0]))
    with pytest.raises(ValueError, match="rows"):
        cons.monotone_relative_bound([0, 1, 2], np.array([1.0, 2.0]))


def test_training_file_injected_flow_bound():
    """Cases 35 (0.766 ms, 2300 rpm) and 25 (0.852 ms, 1900 rpm), both at 1500 bar: the shorter
    command injected more per injection, so no speed-independent law monotone in (ET, p) can be
    within 4.2 % of both; by hand from the two rows (9.06 and 6.88 g/s, 5 injectors, one
    injection per 2 revolutions)."""
    m35 = 9.06 / (5 * 2300 / 120)
    m25 = 6.88 / (5 * 1900 / 120)
    by_hand = 100 * (m35 - m25) / (m35 + m25)
    assert by_hand == pytest.approx(4.207, abs=1e-3)
    data = cal.load_data(cr.operating.TRAINING_POINTS_CSV)
    b = cons.injector_law_bound(data)
    assert b["cases"] == ("35", "25")
    assert b["percent"] == pytest.approx(by_hand, rel=1e-9)
    assert b["points"] == 31
    # leaving out the near-zero injections (< 1 g/s) does not change it
    b1 = cons.injector_law_bound(data, min_flow_g_s=1.0)
    assert b1["points"] == 27 and b1["percent"] == pytest.approx(by_hand, rel=1e-9)


def test_required_imv_area_is_the_curve_where_the_model_predicted_the_pressure():
    """Put the mean-value model's own free-rail stationary pressures in place of the measured
    ones: the IMV area that closes the rail balance there is the set's curve at each current."""
    import dataclasses

    ps = cr.load_params("xpi_calibrated_linear")
    data = cal.load_data(cr.operating.TRAINING_POINTS_CSV).subset([2, 14, 25, 30])  # cases 3, 18, 34, 41
    pred = cal.predict(ps, data)
    assert all(s == "converged" for s in pred["status"])
    own = dataclasses.replace(data, targets={**data.targets, "rail_pressure_bar": pred["rail_pressure_bar"]})
    r = cons.required_imv_area(ps, own)
    assert r["converged"].all()
    np.testing.assert_allclose(r["area_percent"], r["curve_percent"], rtol=1e-6)
    assert np.max(np.abs(r["balance_g_s"])) <= 1e-6
    # at the measured pressures the areas differ from the curve (the fit's residuals), and they
    # close the balance there too
    m = cons.required_imv_area(ps, data)
    assert m["converged"].all() and np.max(np.abs(m["area_percent"] / m["curve_percent"] - 1)) > 1e-3


def test_required_imv_area_refuses_an_unknown_model():
    from cyclerail.parameters import ParameterError

    data = cal.load_data(cr.operating.TRAINING_POINTS_CSV).subset([0])
    with pytest.raises(ParameterError, match="model"):
        cons.required_imv_area(cr.load_params("xpi_default"), data, model="gt-fuel")


@pytest.mark.slow
def test_required_imv_area_cycle_model_closes_the_rail_balance():
    """The cycle-model path: fixed-rail batch runs at the measured pressure; case 29 (1900 rpm,
    1.05 A). The needed area closes the cycle-mean rail balance, and it lies within the App. D
    spread of the mean-value model's (the cycle model needs up to ~13 % more area)."""
    ps = cr.load_params("xpi_calibrated")
    data = cal.load_data(cr.operating.TRAINING_POINTS_CSV).subset([21])
    assert data.rows[0]["case"] == "29"
    c = cons.required_imv_area(ps, data, model="cycle")
    assert c["converged"].all() and abs(float(c["balance_g_s"][0])) <= 0.05
    m = cons.required_imv_area(ps, data)
    assert 0.95 <= float(c["area_percent"][0] / m["area_percent"][0]) <= 1.2


def test_imv_area_plot(tmp_path):
    ps = cr.load_params("xpi_calibrated_linear")
    data = cal.load_data(cr.operating.TRAINING_POINTS_CSV).subset([2, 14, 25, 30])  # (the compiled batch above)
    p = cons.imv_area_plot(ps, data, tmp_path)
    assert p.name == "imv_area_needed.png" and p.stat().st_size > 20_000
