"""The arm's noise levels: one per kind (translation, rotation) unless the data show the tool axes
differ (Bartlett's test), one per tool axis when asked."""

import numpy as np
import pytest
from hybrid_handeye.calibrate.bundle import bundle_adjust
from hybrid_handeye.calibrate.bundle.noise import bartlett_p, decide_pooling, initial_pooling, pool_axes
from hybrid_handeye.calibrate.errors import CalibrationInputError
from scipy import stats

from tests.support.robot_error import perturb_tcp
from tests.support.synthetic import simulate


def _components(samples):
    """Square sums about the mean and their degrees of freedom, as the solve hands them over."""
    return (np.array([np.sum((x - x.mean()) ** 2) for x in samples]), np.array([len(x) - 1.0 for x in samples]))


@pytest.mark.parametrize("scales", [(1.0, 1.0, 1.0), (1.0, 1.3, 0.8), (1.0, 2.0, 0.5)])
def test_bartlett_p_is_scipys(scales):
    rng = np.random.default_rng(4)
    samples = [rng.normal(scale=s, size=n) for s, n in zip(scales, (12, 20, 9))]
    assert bartlett_p(*_components(samples)) == pytest.approx(stats.bartlett(*samples).pvalue, rel=1e-9)


def test_bartlett_p_skips_components_without_a_degree_of_freedom():
    ss, red = np.array([2.0, 8.0, 1e-9]), np.array([10.0, 10.0, 0.3])
    assert bartlett_p(ss, red) == pytest.approx(bartlett_p(ss[:2], red[:2]))
    assert bartlett_p(ss[:1], red[:1]) == 1.0


def test_pool_axes_pools_every_kind_not_told_apart():
    ss = np.array([1.0, 1.1, 0.9, 4.0, 0.01, 0.01])
    red = np.full(6, 10.0)
    share = np.array([0.9, 0.6, 0.3, 0.5, 0.5, 0.2])
    for pooled in ((True, False), (None, False)):
        s_, r_, sh = pool_axes(ss, red, share, pooled)
        np.testing.assert_allclose(s_[:3], 3.0)
        np.testing.assert_allclose(r_[:3], 30.0)
        np.testing.assert_allclose(sh[:3], 0.6)
        assert np.array_equal(s_[3:], ss[3:]) and np.array_equal(sh[3:], share[3:])


def test_a_kind_is_split_into_axes_for_good_once_the_test_rejects_one_level():
    assert initial_pooling("auto") == (None, None)
    assert initial_pooling("pooled") == (True, True) and initial_pooling("per-axis") == (False, False)
    assert decide_pooling((None, None), (0.5, 1e-4)) == (None, False)
    assert decide_pooling((None, False), (0.9, 0.9)) == (None, False)  # split for good
    assert decide_pooling((True, True), (1e-9, 1e-9)) == (True, True)  # asked for: kept


@pytest.fixture(scope="module")
def geometry():
    return simulate(n_groups=3, per_group=10, noise_px=0.3, rng=100, noise_rng=1000)[0]


def test_alike_tool_axes_share_one_level(geometry):
    ds, _ = perturb_tcp(geometry, 0.5e-3, np.radians(0.05), rng=2000, frame="tool")
    res = bundle_adjust(ds, empirical_sigma=False)
    nz = res.noise
    assert nz.robot_pooled == (True, True)
    assert np.ptp(nz.robot_translation_mm_tool_xyz) < 1e-9 and np.ptp(nz.robot_rotation_deg_tool_xyz) < 1e-9
    assert 0.35 < nz.robot_translation_mm < 0.65 and 0.035 < nz.robot_rotation_deg < 0.065, nz
    assert nz.to_dict()["robot_levels"] == {"translation": "one for the tool axes", "rotation": "one for the tool axes"}


def test_tool_axes_the_data_tell_apart_keep_their_own_levels(geometry):
    st = np.array([1.0e-3, 0.5e-3, 0.1e-3])
    ds, _ = perturb_tcp(geometry, st, np.radians(0.03), rng=2000, frame="tool")
    auto = bundle_adjust(ds, empirical_sigma=False).noise
    assert auto.robot_pooled[0] is False
    t = np.array(auto.robot_translation_mm_tool_xyz)
    assert t[0] > 1.4 * t[1] > 1.4 * 1.4 * t[2], t  # 1 : 0.5 : 0.1 mm injected
    assert 0.7 < t[0] < 1.3, t
    pooled = bundle_adjust(ds, empirical_sigma=False, arm_noise="pooled").noise
    assert pooled.robot_pooled == (True, True) and np.ptp(pooled.robot_translation_mm_tool_xyz) < 1e-9


def test_an_unknown_arm_noise_mode_is_refused(geometry):
    with pytest.raises(CalibrationInputError, match="arm noise 'six'"):
        bundle_adjust(geometry, arm_noise="six")


def test_command_line_option():
    import argparse

    from hybrid_handeye.calibrate import calibrate_cmd
    from hybrid_handeye.calibrate.solve_options import SolveOptions

    p = argparse.ArgumentParser(exit_on_error=False)
    calibrate_cmd.add_arguments(p)
    args = ["x.mcap", "--out", "o"]
    assert SolveOptions.from_args(p.parse_args(args + ["--arm-noise", "per-axis"])).bundle.arm_noise == "per-axis"
    assert SolveOptions.from_args(p.parse_args(args)).bundle.arm_noise == "auto"
    with pytest.raises(argparse.ArgumentError, match="six"):
        p.parse_args(args + ["--arm-noise", "six"])
