"""Image-level bundle adjustment on synthetic corner observations (true projections + pixel noise)."""

import cv2
import numpy as np
import pytest
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.board import object_points
from hybrid_handeye.calibrate.bundle import bundle_adjust, project_normalized, project_points, solve_ax_xb
from hybrid_handeye.calibrate.errors import CalibrationInputError, DegenerateDataError
from hybrid_handeye.recordings.rig import CameraIntrinsics

from tests.support.synthetic import default_intrinsics, simulate


def errors(res, truth, name):
    r, t = tf.pose_error(res.cameras[name], truth.cameras[name])
    c = res.covariance[name]
    return r, t, np.sqrt(np.trace(c[3:, 3:])), np.sqrt(np.trace(c[:3, :3]))


def assert_within_sigma(res, truth, k=4.0):
    for name in truth.cameras:
        r, t, sr, st = errors(res, truth, name)
        assert 1e-7 < st < 1e-3 and 1e-7 < sr < np.radians(0.1), (name, st, sr)  # sane sigma
        assert t < k * st and r < k * sr, (name, t, st, r, sr)


@pytest.mark.parametrize("n", [4, 5, 8, 12, 14])
def test_projection_matches_opencv(n):
    rng = np.random.default_rng(n)
    dist = np.array([-0.2, 0.05, 0.001, -0.002, 0.01, 0.02, -0.01, 0.005, 0.001, -0.001, 0.002, 0.0005,
                     0.01, -0.02])[:n]
    K = np.array([[900.0, 0, 610], [0, 905.0, 470], [0, 0, 1]])
    P = rng.uniform([-0.3, -0.2, 0.6], [0.3, 0.2, 1.2], size=(50, 3))
    ref, _ = cv2.projectPoints(P.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, dist)
    ours = project_normalized(P[:, :2] / P[:, 2:], K, dist)
    np.testing.assert_allclose(ours, ref.reshape(-1, 2), atol=1e-6)
    np.testing.assert_allclose(project_points(np.eye(4), P, K, dist), ref.reshape(-1, 2), atol=1e-6)


def test_ax_xb_closed_form_exact():
    rng = np.random.default_rng(3)
    X = tf.make_T(tf.exp_so3(rng.normal(size=3)), rng.normal(size=3) * 0.1)
    A = np.array([tf.make_T(tf.exp_so3(rng.normal(size=3) * 0.4), rng.normal(size=3) * 0.2) for _ in range(6)])
    B = np.einsum("ij,njk,kl->nil", tf.inv_T(X), A, X)
    r, t = tf.pose_error(solve_ax_xb(A, B, "test"), X)
    assert r < 1e-9 and t < 1e-9
    axis = np.array([0, 0, 1.0])
    A1 = np.array([tf.make_T(tf.exp_so3(axis * a), rng.normal(size=3)) for a in (0.3, 0.5, 0.7)])
    with pytest.raises(DegenerateDataError, match="same axis"):
        solve_ax_xb(A1, np.einsum("ij,njk,kl->nil", tf.inv_T(X), A1, X), "camera 'wrist'")


@pytest.mark.parametrize("rig", [
    dict(wrist=1, fixed=1, n_groups=4, per_group=6),  # hybrid
    dict(wrist=1, fixed=0, n_groups=1, per_group=10),  # classic eye-in-hand, one static board pose
    dict(wrist=0, fixed=1, n_groups=2, per_group=10, board_mount="tool"),  # eye-to-hand, board on the tool
    dict(wrist=2, fixed=2, n_groups=3, per_group=6),  # several cameras of each kind
], ids=["hybrid", "wrist-only", "fixed-only-tool", "2wrist-2fixed"])
def test_recovers_truth_within_reported_sigma(rig):
    ds, truth = simulate(noise_px=0.3, rng=11, **rig)
    res = bundle_adjust(ds, board_mount=rig.get("board_mount", "static"))
    assert set(res.cameras) == set(truth.cameras)
    assert res.convergence.converged
    assert abs(res.sigma_px - 0.3) < 0.03  # the noise is estimated from the residuals
    assert not res.view_flagged.any()
    assert_within_sigma(res, truth)
    for name in truth.cameras:  # better than the PnP/closed-form start
        r0, t0 = tf.pose_error(res.initial[name], truth.cameras[name])
        assert errors(res, truth, name)[1] <= t0 + 1e-6
    if rig.get("board_mount") == "tool":
        r, t = tf.pose_error(res.T_tcp_board, truth.T_tcp_board)
        assert t < 1e-3 and r < np.radians(0.05)
    else:
        for g, T in truth.T_base_board.items():
            r, t = tf.pose_error(res.board_poses[g], T)
            assert t < 1e-3 and r < np.radians(0.05)
    out = res.to_calibration_result(ds)
    assert out.cameras[next(iter(truth.cameras))].sigma_translation_mm > 0
    assert out.extra["board_mount"] == rig.get("board_mount", "static")


def test_noise_free_is_exact():
    ds, truth = simulate(noise_px=0.0, rng=5, n_groups=3, per_group=5)
    res = bundle_adjust(ds)
    for name in truth.cameras:
        r, t = tf.pose_error(res.cameras[name], truth.cameras[name])
        assert t < 1e-7 and r < 1e-8


def test_unsolvable_rigs_are_refused():
    ds, _ = simulate(wrist=1, fixed=1, n_groups=2, per_group=5, rng=1)
    fixed_only = type(ds)(board=ds.board, cameras={"fixed": ds.cameras["fixed"]},
                          views=[v for v in ds.views if v.camera == "fixed"], samples=ds.samples)
    with pytest.raises(DegenerateDataError, match="board-mount tool"):
        bundle_adjust(fixed_only)
    with pytest.raises(DegenerateDataError, match="wrist"):
        bundle_adjust(ds, board_mount="tool")


def test_intrinsics_refinement_recovers_perturbed_intrinsics():
    true_intr = default_intrinsics()
    ds, truth = simulate(wrist=1, fixed=1, n_groups=5, per_group=8, noise_px=0.3, rng=21)
    K = true_intr.K.copy()
    K[0, 0] *= 1.02
    K[1, 1] *= 0.98
    K[0, 2] += 6.0
    K[1, 2] -= 4.0
    d = true_intr.dist.copy()
    d[0] += 0.02
    bad = CameraIntrinsics(size=true_intr.size, K=K, dist=d)
    from dataclasses import replace

    ds.cameras = {n: replace(c, intrinsics=bad) for n, c in ds.cameras.items()}
    with pytest.raises(CalibrationInputError, match="refine-intrinsics"):  # 2 % focal error: the scale is off
        bundle_adjust(ds)
    fixed_res = bundle_adjust(ds, check_board_scale=False)
    res = bundle_adjust(ds, refine_intrinsics=True)
    assert abs(res.board_scale["factor"] - 1) < 1e-3
    for n in truth.cameras:
        Kr, dr = res.intrinsics[n].K, res.intrinsics[n].dist
        sig = res.intrinsics_sigma[n]
        dK = Kr - true_intr.K
        for (i, j), key in zip([(0, 0), (1, 1), (0, 2), (1, 2)], ["fx", "fy", "cx", "cy"]):
            assert abs(dK[i, j]) < 4 * sig[key], (n, key, dK[i, j], sig[key])  # consistent with its sigma
            assert abs(dK[i, j]) < abs((K - true_intr.K)[i, j]) / 4  # and far closer than the start
        assert abs(dr[0] - true_intr.dist[0]) < 4 * sig["dist"][0]
        if n == "wrist":  # the wrist camera sees the board from many angles: tight
            assert abs(dK[0, 0]) / true_intr.K[0, 0] < 1e-3 and abs(dK[0, 2]) < 2.0
        # refined extrinsics are good; with the wrong intrinsics kept fixed they are not
        r, t = tf.pose_error(res.cameras[n], truth.cameras[n])
        r_f, t_f = tf.pose_error(fixed_res.cameras[n], truth.cameras[n])
        assert t < 4 * np.sqrt(np.trace(res.covariance[n][:3, :3]))
        assert t < 0.5 * t_f
    assert fixed_res.camera_rms["wrist"] > 2 * res.camera_rms["wrist"]
    out = res.to_calibration_result(ds)
    assert out.cameras["wrist"].intrinsics["K"][0][0] == pytest.approx(res.intrinsics["wrist"].K[0, 0])


def _reobserve(ds, truth, sample, T_base_board_moved, rng):
    """Replace the views of ``sample`` by observations of a board moved to ``T_base_board_moved``."""
    _, P = object_points(ds.board)
    for v in ds.views:
        if v.sample != sample:
            continue
        Tc = truth.cameras[v.camera]
        T_cb = (tf.inv_T(Tc) @ tf.inv_T(v.T_base_tcp) @ T_base_board_moved if ds.cameras[v.camera].mount == "wrist"
                else tf.inv_T(Tc) @ T_base_board_moved)
        intr = ds.cameras[v.camera].intrinsics
        v.corners_px = project_points(T_cb, P[v.corner_ids], intr.K, intr.dist) + rng.normal(
            scale=0.3, size=(v.count, 2))


def test_corrupted_views_are_flagged_and_do_not_bias():
    rng = np.random.default_rng(7)
    ds, truth = simulate(wrist=1, fixed=1, n_groups=4, per_group=8, noise_px=0.3, rng=31)
    # the board bumped by 5 mm / 2 degrees during one sample
    bumped = 9
    g = ds.samples[bumped][0]
    T_moved = tf.make_T(tf.exp_so3(np.radians(2.0) * np.array([0.6, 0.8, 0.0])), [0.003, -0.004, 0.0]) \
        @ truth.T_base_board[g]
    _reobserve(ds, truth, bumped, T_moved, rng)
    # wrong corner ids in one view (ids shifted by one)
    wrong = next(i for i, v in enumerate(ds.views) if v.sample == 20 and v.camera == "wrist")
    v = ds.views[wrong]
    v.corner_ids = (v.corner_ids + 1) % 88
    res = bundle_adjust(ds)
    flagged = {(ds.views[i].camera, ds.views[i].sample) for i in np.nonzero(res.view_flagged)[0]}
    assert ("wrist", bumped) in flagged and ("fixed", bumped) in flagged
    assert ("wrist", 20) in flagged
    assert len(flagged) <= 4
    assert_within_sigma(res, truth)
    out = res.to_calibration_result(ds)
    assert {(d["camera"], d["sample"]) for d in out.extra["outlier_views"]} == flagged
    assert any("outlier" in w for w in out.warnings)
    # without flagging (robust loss alone, views kept) the estimate is still sane but not better
    kept = bundle_adjust(ds, exclude_outliers=False, loss="linear")
    t_kept = tf.pose_error(kept.cameras["fixed"], truth.cameras["fixed"])[1]
    t_res = tf.pose_error(res.cameras["fixed"], truth.cameras["fixed"])[1]
    assert t_res < t_kept


def test_robust_scale_follows_the_noise():
    ds, truth = simulate(n_groups=3, per_group=6, noise_px=1.2, rng=13)
    res = bundle_adjust(ds)
    assert abs(res.sigma_px - 1.2) < 0.1  # not shrunk by a loss turning at 1 px
    assert 3.0 < res.convergence.loss_scale_px < 4.5
    assert not res.view_flagged.any()
    assert_within_sigma(res, truth)


def test_single_bad_corners_are_dropped_not_their_view():
    ds, truth = simulate(n_groups=3, per_group=6, noise_px=0.3, rng=17)
    i = next(k for k, v in enumerate(ds.views) if v.camera == "wrist" and v.sample == 4)
    ds.views[i].corners_px[[3, 40]] += [[12.0, -5.0], [-4.0, 9.0]]  # two mislocated corners
    res = bundle_adjust(ds)
    assert not res.view_flagged[i]
    assert set(np.nonzero(~res.corner_keep[i])[0]) == {3, 40}
    assert res.view_rms[i] < 0.6
    assert_within_sigma(res, truth)
    d = res.to_calibration_result(ds).extra["view_residuals"][i]
    assert d["corners_rejected"] == 2 and not d["outlier"]


@pytest.mark.parametrize("printed_scale, outcome", [
    (1.0, None), (0.997, "warning"), (0.97, "error"), (1.15, "error"), (1e-3, "error")],
    ids=["right", "0.3%", "3%", "15%", "mm-for-m"])
def test_board_size_is_checked_against_the_arm_motion(printed_scale, outcome):
    """A board printed at another scale than the rig file says (a printer's fit-to-page, square
    size in mm) gives PnP translations off by that factor: a silent mm-level bias unless caught."""
    from dataclasses import replace

    ds, truth = simulate(n_groups=3, per_group=6, noise_px=0.3, rng=5)
    ds.board = replace(ds.board, square_length_m=ds.board.square_length_m / printed_scale,
                       marker_length_m=ds.board.marker_length_m / printed_scale)
    if outcome == "error":
        with pytest.raises(CalibrationInputError, match=r"board\.square_length_m.*30\.0\d\d mm by|squares measure"):
            bundle_adjust(ds)
        return
    res = bundle_adjust(ds)
    assert abs(res.board_scale["factor"] * ds.board.square_length_m - 0.03) < 3 * res.board_scale["sigma"] * 0.03 + 1e-6
    warned = [w for w in res.warnings if "board.square_length_m" in w]
    assert bool(warned) == (outcome == "warning"), res.warnings
    assert "board_scale_by_arm_motion" in res.to_calibration_result(ds).extra


def test_arm_poses_that_do_not_change_are_named():
    """The images change but samples.csv repeats one pose (e.g. a copy-paste error)."""
    ds, _ = simulate(n_groups=2, per_group=6, noise_px=0.3, rng=5)
    for v in ds.views:
        v.T_base_tcp = ds.samples[0][1]
    with pytest.raises(DegenerateDataError, match="arm poses do not belong to the images"):
        bundle_adjust(ds)


def _with_poses(ds, convert):
    for v in ds.views:
        v.T_base_tcp = convert(v.T_base_tcp)
    return ds


@pytest.mark.parametrize("convert, says", [
    (tf.inv_T, r"if each pose is inverted: the file holds T_tcp_base"),
    (lambda A: tf.make_T(A[:3, :3], A[:3, 3] * 1000.0), r"if the positions are read as millimetres"),
], ids=["inverted", "millimetres"])
def test_mixed_up_arm_poses_are_named(convert, says):
    ds, _ = simulate(n_groups=2, per_group=6, noise_px=0.3, rng=5)
    with pytest.raises(CalibrationInputError, match=says):
        bundle_adjust(_with_poses(ds, convert))


def test_board_moved_within_a_labelled_group_is_named():
    """Three board poses all labelled group 0: the closed form's rotations cannot fit."""
    ds, _ = simulate(n_groups=3, per_group=6, noise_px=0.3, rng=5)
    for v in ds.views:
        v.group = 0
    with pytest.raises(CalibrationInputError, match=r"did not move within a group \(group numbers\)"):
        bundle_adjust(ds)


def test_intrinsics_that_do_not_fit_the_images_are_warned_about():
    """0.3 % of focal length moves the cameras by 1-3 mm while the reprojection error hardly
    changes; the one-step check with the intrinsics free names the camera and the fix."""
    from dataclasses import replace

    ds, truth = simulate(n_groups=5, per_group=10, noise_px=0.15, rng=3)
    clean = bundle_adjust(ds)
    assert not clean.warnings, clean.warnings
    assert clean.intrinsics_check["wrist"]["shift_mm"] < 3 * clean.intrinsics_check["wrist"]["sigma_mm"]
    intr = default_intrinsics()
    K = intr.K.copy()
    K[0, 0] *= 1.003
    K[1, 1] *= 1.003
    ds.cameras = {n: replace(c, intrinsics=CameraIntrinsics(intr.size, K, intr.dist)) for n, c in ds.cameras.items()}
    res = bundle_adjust(ds)
    assert tf.pose_error(res.cameras["wrist"], truth.cameras["wrist"])[1] > 1e-3  # the silent error it guards
    warned = [w for w in res.warnings if "do not fit the rig file's intrinsics" in w]
    assert len(warned) >= 1 and "camera 'wrist'" in warned[0] and "--refine-intrinsics" in warned[0], res.warnings
    assert res.intrinsics_check["wrist"]["fx_percent"] == pytest.approx(-0.3, abs=0.1)
    assert "intrinsics_check" in res.to_calibration_result(ds).extra


def test_one_group_hybrid_solves_and_warns_for_the_fixed_camera():
    ds, truth = simulate(n_groups=1, per_group=8, noise_px=0.3, rng=1)
    res = bundle_adjust(ds)
    assert any("camera 'fixed' saw the board in one group only" in w for w in res.warnings), res.warnings
    assert_within_sigma(res, truth, k=4.0)


def test_a_camera_that_does_not_move_with_the_tool_is_named():
    """A fixed camera's views labelled as the wrist camera (swapped image folders, wrong mount)."""
    ds, _ = simulate(n_groups=2, per_group=6, noise_px=0.3, rng=5)
    ds.views = [v for v in ds.views if v.camera == "fixed"]
    for v in ds.views:
        v.camera = "wrist"
    ds.cameras = {"wrist": ds.cameras["wrist"]}
    with pytest.raises(DegenerateDataError,
                       match=r"by only [0-9.]+ degrees: camera and board did not move relative to each other.*mount"):
        bundle_adjust(ds)


def test_a_wrist_camera_declared_fixed_is_left_out_with_the_reason():
    from dataclasses import replace

    ds, truth = simulate(wrist=2, fixed=1, n_groups=3, per_group=6, noise_px=0.3, rng=5)
    ds.cameras["wrist2"] = replace(ds.cameras["wrist2"], mount="fixed")
    res = bundle_adjust(ds)
    assert "wrist2" not in res.cameras
    assert any("camera 'wrist2' (mount: fixed): every view was flagged" in w and "mount: wrist" in w
               for w in res.warnings), res.warnings
    for n in ("wrist", "fixed"):  # the others are still right
        assert tf.pose_error(res.cameras[n], truth.cameras[n])[1] < 1e-3
