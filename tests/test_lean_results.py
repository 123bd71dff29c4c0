"""Lean results (issue 15): cheap percentiles, default collector spacing, compact results.

The percentiles are read by a compiled walk down each histogram row from the
bin of the row's exact maximum; they must be the same bits as the numpy
formulation they replaced (kept here as the reference).
"""

import numpy as np
import pytest

import rockfrag_gis as rf
from rockfrag_gis.model import montecarlo as mc

SUB = rf.Substrate(cor_n0=rf.Normal(0.4, 0.04), cor_t=rf.Normal(0.8, 0.04), friction_angle=rf.Normal(30, 2))
PROFILE = rf.Profile([0, 30, 50, 52, 80, 200], [60, 35, 20, 12, 10, 8], SUB)
BREAKABLE = rf.Block(volume=rf.Normal(1.0, 0.2), rock_mass="moderately_fractured", tensile_strength=rf.Normal(3e6, 3e5))
RELEASE = rf.Release(x=1.0, height=2.0)
QUANTITIES = ("height_m", "speed_mps", "energy_j", "mass_kg")


def numpy_percentiles(hist, edges, q):
    """The numpy formulation the compiled percentiles replaced (cumulative sum + searchsorted)."""
    cum = np.cumsum(hist, axis=1)
    total = cum[:, -1]
    rows = np.arange(hist.shape[0])
    rank = q / 100.0 * np.maximum(total - 1, 0)
    i0 = np.floor(rank)
    i1 = np.minimum(i0 + 1, np.maximum(total - 1, 0))

    def order_statistic(i):
        b = np.zeros(hist.shape[0], dtype=np.int64)
        for k in np.flatnonzero(total > 0):
            b[k] = np.searchsorted(cum[k], i[k], side="right")
        b = np.minimum(b, hist.shape[1] - 1)
        count = np.maximum(hist[rows, b], 1)
        pos = np.clip((i - (cum[rows, b] - hist[rows, b]) + 0.5) / count, 0.0, 1.0)
        lo, hi = edges[b, 0], edges[b, 1]
        with np.errstate(invalid="ignore"):
            return np.where(np.isfinite(hi), lo + (hi - lo) * pos, lo)

    a, b = order_statistic(i0), order_statistic(i1)
    with np.errstate(invalid="ignore"):
        out = a + (rank - i0) * (b - a)
    out[total == 0] = np.nan
    return out


def test_histogram_rows_add_up_to_the_passing_counts():
    # The percentile walk takes the row total from passing_count: every crossing adds one to each histogram.
    res = rf.simulate(PROFILE, BREAKABLE, RELEASE, 300, seed=4)
    acc = res.along._acc
    assert res.summary["fragments_per_run"] > 0
    for name in ("hist_h", "hist_v2", "hist_e", "hist_m"):
        np.testing.assert_array_equal(getattr(acc, name).sum(axis=1), acc.pass_count, err_msg=name)


@pytest.mark.parametrize("n, seed", [(1, 3), (7, 5), (400, 8)])
def test_along_profile_percentiles_are_the_bits_of_the_numpy_formulation(n, seed):
    res = rf.simulate(PROFILE, BREAKABLE, RELEASE, n, seed=seed)
    along = res.along
    assert (along.passing_count == 0).any() and (along.passing_count > 0).any()
    for quantity in QUANTITIES:
        hist, edges = along.histogram(quantity)
        for q in (0, 1, 50, 95, 99.9, 100):
            ref = numpy_percentiles(hist, edges, q)
            if quantity == "speed_mps":
                ref = np.sqrt(ref)
            np.testing.assert_array_equal(along.percentile(quantity, q), ref, err_msg=f"{quantity} P{q}")
    # The mass maximum is the upper edge of the last bin used.
    hist, edges = along.histogram("mass_kg")
    last = np.array([np.flatnonzero(r).max() if r.any() else 0 for r in hist])
    expected = np.where(along.passing_count > 0, edges[last, 1], np.nan)
    np.testing.assert_array_equal(along.maximum("mass_kg"), expected)


def test_compact_result_keeps_its_numbers_and_drops_the_histograms():
    full = rf.simulate(PROFILE, BREAKABLE, RELEASE, 200, seed=9, percentiles=(50, 90))
    lean = rf.simulate(PROFILE, BREAKABLE, RELEASE, 200, seed=9, percentiles=(50, 90), keep_histograms=False)
    assert lean.along.compacted and not full.along.compacted
    assert lean.summary.keys() == full.summary.keys()
    for k, v in full.summary.items():
        assert lean.summary[k] == v or (np.isnan(v) and np.isnan(lean.summary[k])), k
    assert lean.along.to_frame((50, 90)).equals(full.along.to_frame((50, 90)))
    assert lean.along.to_frame((95,)).equals(full.along.to_frame((95,)))
    assert lean.pieces.equals(full.pieces)
    with pytest.raises(KeyError, match="percentile 99 of energy_j was not kept"):
        lean.along.percentile("energy_j", 99)
    with pytest.raises(KeyError, match="histograms were dropped"):
        lean.along.histogram("height_m")
    # compact() on a full result gives the same as keep_histograms=False.
    assert full.compact() is full and full.along.to_frame((50, 90)).equals(lean.along.to_frame((50, 90)))


def test_default_collector_spacing_follows_the_profile_length():
    assert mc.default_grid_step_m(200.0) == 1.0
    assert mc.default_grid_step_m(500.0) == 1.0
    assert mc.default_grid_step_m(501.0) == 2.0
    assert mc.default_grid_step_m(1200.0) == 2.5
    assert mc.default_grid_step_m(2000.0) == 5.0
    assert mc.default_grid_step_m(2600.0) == 10.0
    assert mc.default_grid_step_m(30_000.0) == 100.0
    long = rf.Profile([0, 200, 2000], [400, 250, 0], SUB)
    res = rf.simulate(long, rf.Block(1.0), RELEASE, 5, seed=1)
    assert res.along.x_m[1] - res.along.x_m[0] == 5.0 and res.along.x_m.size == 401
    # An explicit step is used exactly, however long the profile.
    res = rf.simulate(long, rf.Block(1.0), RELEASE, 5, seed=1, grid_step_m=0.5)
    assert res.along.x_m.size == 4001 and res.along.x_m[1] == 0.5
    # The benchmark profile keeps its 1 m collectors.
    assert rf.simulate(PROFILE, rf.Block(1.0), RELEASE, 2, seed=1).along.x_m.size == 201


@pytest.mark.parametrize("n", [1, 2, 3, 7, 1000, 4321])
def test_runout_percentiles_from_one_partition_are_the_bits_of_one_call_each(n):
    from rockfrag_gis.model.stats import percentile, percentiles

    v = np.random.default_rng(n).lognormal(3.0, 2.0, n)
    qs = (50.0, 95.0, 99.0, 5.0, 12.5)
    assert percentiles(v, qs) == [float(np.percentile(v, q)) for q in qs] == [percentile(v, q) for q in qs]
    assert all(np.isnan(percentiles(np.empty(0), qs)))
