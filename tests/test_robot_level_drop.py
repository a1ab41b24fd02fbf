"""A robot noise level the data do not support is dropped (the arm exact there), so the 1-sigma
at zero robot error is the plain bundle adjustment's; one the data need is kept."""

import numpy as np
import pytest
from hybrid_handeye.calibrate.bundle import bundle_adjust

from tests.support.robot_error import perturb_tcp
from tests.support.synthetic import simulate


def _sigma_mm(res, n):
    return float(np.sqrt(np.trace(res.covariance[n][:3, :3])) * 1e3)


@pytest.fixture(scope="module")
def clean():
    return simulate(n_groups=4, per_group=6, noise_px=0.3, rng=11)[0]


def test_no_robot_error_gives_the_exact_arms_sigma(clean):
    eiv = bundle_adjust(clean, empirical_sigma=False)
    exact = bundle_adjust(clean, empirical_sigma=False, robot_error=False)
    nz = eiv.noise  # the levels the prior pinned are at the floor (1e-6 m, 1e-6 rad)
    assert max(nz.robot_rotation_deg_tool_xyz) < 1e-4 and max(nz.robot_translation_mm_tool_xyz[:2]) < 2e-3, nz
    # held up by the prior they inflated the wrist's 1-sigma by 10 % here
    assert _sigma_mm(eiv, "wrist") == pytest.approx(_sigma_mm(exact, "wrist"), rel=0.04)
    assert _sigma_mm(eiv, "fixed") == pytest.approx(_sigma_mm(exact, "fixed"), rel=0.02)


def test_a_robot_error_the_data_show_is_kept(clean):
    ds, _ = perturb_tcp(clean, 0.2e-3, np.radians(0.02), rng=3)
    res = bundle_adjust(ds, empirical_sigma=False)
    assert 0.12 < res.noise.robot_translation_mm < 0.3, res.noise  # 0.2 mm per axis injected
    assert 0.012 < res.noise.robot_rotation_deg < 0.03, res.noise  # 0.02 deg per axis
    assert 0.25 < res.noise.pixel_px < 0.35  # not absorbed by the pixels
