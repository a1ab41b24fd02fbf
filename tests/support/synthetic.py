"""Synthetic corner observations of a simulated rig (no rendering): the true board corners
projected through the true poses and intrinsics, plus Gaussian pixel noise.

For tests and benchmarks of the image-level estimator. Geometry: the robot base at the origin
(z up), the board about 0.55 m in front of it; wrist cameras look down at the board from
0.35-0.5 m; fixed cameras stand 0.8-1 m from the board. With ``board_mount="tool"`` the board is
held by the tool and the fixed cameras watch it.

A real arm's error (``robot_error_mm`` > 0): each pose the geometry asks for is the pose the
robot reports; its joints come from the nominal UR5's inverse kinematics (the arm on a pedestal,
:data:`ARM_MOUNT`), the true pose (what the cameras see, ``Truth.T_base_tcp``) from a perturbed
parameter set, and the reported pose carries reading noise: :data:`kinematics.UR5_TYPICAL_ERROR`
scaled so that the RMS of the reported minus true TCP position over the dataset's samples is
``robot_error_mm`` (realised in ``Truth.robot_error_mm``). The dataset then holds the joints
(``Dataset.joints``) and names the robot (a UR5, the flange as the TCP), as a recording does.
With ``factory_calibration`` (an :class:`kinematics.ArmErrorModel`, e.g.
:data:`kinematics.UR_FACTORY_CALIBRATION`) the robot's controller reports through its own
calibrated table, the nominal UR5's perturbed once by a draw of it (``Truth.controller_arm``), as
a real UR does: the joints come from that table's inverse, the true arm is that table perturbed,
and ``robot_error_mm`` is the true arm's error against it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from hybrid_handeye import kinematics
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.board import object_points
from hybrid_handeye.calibrate.dataset import Dataset, View
from hybrid_handeye.recordings.rig import BoardSpec, CameraIntrinsics, CameraSpec

BOARD_88 = BoardSpec(type="charuco", squares=(12, 9), square_length_m=0.03, marker_length_m=0.022,
                     dictionary="DICT_5X5_100")


@dataclass
class Truth:
    cameras: dict[str, np.ndarray]  # T_tcp_cam (wrist) / T_base_cam (fixed)
    T_base_board: dict[int, np.ndarray] = field(default_factory=dict)  # per group (static board)
    T_tcp_board: np.ndarray | None = None  # board on the tool
    intrinsics: dict[str, CameraIntrinsics] = field(default_factory=dict)
    T_base_tcp: dict[int, np.ndarray] = field(default_factory=dict)  # per sample: the TRUE tool pose
    robot_error_mm: float = 0.0  # realised RMS of reported minus true TCP position
    arm: kinematics.DHParameters | None = None  # the true arm's parameters (None: a perfect robot)
    controller_arm: kinematics.DHParameters | None = None  # the table the robot reports through (None: a perfect robot)


# The simulated arm's base in the dataset's base frame: on a 0.2 m pedestal, beside the work area,
# where every pose of the generator's geometry is in the UR5's reach.
ARM_MOUNT = tf.make_T(t=[0.1, -0.1, 0.2])
_ARM_NEAR = np.array([0.0, -1.6, 1.6, -1.6, -1.6, 0.0])  # elbow up, wrist down: the IK branch


def default_intrinsics(size=(1280, 960), f=1000.0, dist=(-0.12, 0.08, 0.0005, -0.0003, -0.02)) -> CameraIntrinsics:
    K = np.array([[f, 0, size[0] / 2 - 3.5], [0, f * 1.001, size[1] / 2 + 2.5], [0, 0, 1]])
    return CameraIntrinsics(size=tuple(size), K=K, dist=np.asarray(dist, dtype=float))


def look_at(eye, target, up=(0, 0, 1)) -> np.ndarray:
    """T_world_cam of an OpenCV camera at ``eye`` looking at ``target`` (x right, y down, z forward)."""
    eye, target, up = (np.asarray(v, dtype=float) for v in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, [1.0, 0, 0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return tf.make_T(np.column_stack([x, y, z]), eye)


def _rot(rng, deg):
    return tf.exp_so3(rng.normal(size=3) * np.radians(deg) / np.sqrt(3))


def simulate(wrist: int = 1, fixed: int = 1, n_groups: int = 5, per_group: int = 10, noise_px: float = 0.3,
             board: BoardSpec = BOARD_88, board_mount: str = "static", intrinsics: CameraIntrinsics | None = None,
             rng=None, min_corners: int = 8, noise_rng=None, robot_error_mm: float = 0.0,
             robot_rng=None, factory_calibration: kinematics.ArmErrorModel | None = None) -> tuple[Dataset, Truth]:
    """A dataset of noisy corner observations and the truth that made it.

    ``rng`` seeds the geometry (and the noise unless ``noise_rng`` is given: same geometry,
    fresh noise, for Monte Carlo trials). ``robot_error_mm`` > 0 gives the robot a real arm's
    error (module docstring), drawn from ``robot_rng`` (default: spawned from ``rng``'s seed, so
    the geometry does not change with the error level); the views then see the true poses and
    the dataset holds the reported ones. With ``noise_rng`` given, datasets at different error
    levels share their geometry and pixel noise. ``factory_calibration`` (with ``robot_error_mm``
    > 0): the controller's calibrated table's departure from the nominal one (module docstring;
    None: it reports through the nominal table)."""
    if not (math.isfinite(robot_error_mm) and robot_error_mm >= 0):
        raise ValueError(f"robot_error_mm must be a finite number >= 0, got {robot_error_mm!r}")
    rng = np.random.default_rng(rng)
    if robot_error_mm > 0 and robot_rng is None:
        robot_rng = np.random.default_rng(rng.bit_generator.seed_seq.spawn(1)[0])
    nrng = rng if noise_rng is None else np.random.default_rng(noise_rng)
    intr = intrinsics or default_intrinsics()
    _, P = object_points(board)
    centre = P.mean(axis=0)
    cams: dict[str, CameraSpec] = {}
    truth = Truth(cameras={})
    wrist_names = ["wrist"] + [f"wrist{k}" for k in range(2, wrist + 1)]
    fixed_names = ["fixed"] + [f"fixed{k}" for k in range(2, fixed + 1)]
    for k, n in enumerate(wrist_names[:wrist]):
        # camera ~ along the tool z axis, offset on the flange, slightly tilted
        R = tf.exp_so3(np.array([0.05 * (k + 1), -0.04, np.pi / 2 * k + 0.1]))
        truth.cameras[n] = tf.make_T(R, [0.03 + 0.02 * k, -0.06, 0.04])
        cams[n] = CameraSpec(name=n, mount="wrist", intrinsics=intr)
    for k, n in enumerate(fixed_names[:fixed]):
        az = np.radians(-60 + 50 * k)
        target = np.array([0.55, 0.0, 0.0])
        eye = target + 0.9 * np.array([np.cos(az) * 0.55, np.sin(az) * 0.55, 0.8])
        if board_mount == "tool":
            target = np.array([0.45, 0.0, 0.35])
            eye = target + np.array([0.5 + 0.2 * np.cos(az), 0.6 * np.sin(az), 0.15])
        truth.cameras[n] = look_at(eye, target)
        cams[n] = CameraSpec(name=n, mount="fixed", intrinsics=intr)
    truth.intrinsics = {n: intr for n in cams}

    views: list[View] = []
    samples: dict[int, tuple[int, np.ndarray]] = {}
    pending: list[tuple[int, int, np.ndarray]] = []  # (group, sample, pose) awaiting the robot's error

    def observe(g: int, s: int, A_true: np.ndarray, A_reported: np.ndarray) -> None:
        samples[s] = (g, A_reported)
        truth.T_base_tcp[s] = A_true
        for n, spec in cams.items():
            if board_mount == "static":
                T_cam_board = (tf.inv_T(truth.cameras[n]) @ tf.inv_T(A_true) @ truth.T_base_board[g]
                               if spec.mount == "wrist" else tf.inv_T(truth.cameras[n]) @ truth.T_base_board[g])
            else:
                T_cam_board = tf.inv_T(truth.cameras[n]) @ A_true @ truth.T_tcp_board
            v = _observe(n, g, s, A_reported, T_cam_board, P, intr, noise_px, nrng, min_corners)
            if v is not None:
                views.append(v)

    def emit(g: int, s: int, A: np.ndarray) -> None:
        if robot_error_mm > 0:
            pending.append((g, s, A))
        else:
            observe(g, s, A, A)

    s = 0
    if board_mount == "static":
        if wrist == 0:
            raise ValueError("a static board needs a wrist camera")
        for g in range(n_groups):
            # board flat on the table (z into the board = down), moved and turned per group
            Rb = tf.exp_so3(np.array([np.pi, 0, 0])) @ tf.exp_so3(np.array([0, 0, rng.uniform(-0.6, 0.6)]))
            Rb = _rot(rng, 12) @ Rb
            pos = np.array([0.55 + rng.uniform(-0.08, 0.08), rng.uniform(-0.1, 0.1), 0.0])
            Tbb = tf.make_T(Rb, pos - Rb @ centre)
            truth.T_base_board[g] = Tbb
            c_world = tf.transform_points(Tbb, centre[None])[0]
            for _ in range(per_group):
                eye = c_world + np.array([*rng.uniform(-0.2, 0.2, 2), rng.uniform(0.35, 0.5)])
                T_base_cam = look_at(eye, c_world + np.r_[rng.uniform(-0.03, 0.03, 2), 0], up=(1, 0, 0))
                T_base_cam = T_base_cam @ tf.make_T(tf.exp_so3(np.array([0, 0, rng.uniform(-0.5, 0.5)])))
                emit(g, s, T_base_cam @ tf.inv_T(truth.cameras[wrist_names[0]]))
                s += 1
    else:
        if wrist:
            raise ValueError("with the board on the tool only fixed cameras can be calibrated")
        Z = tf.make_T(tf.exp_so3(np.array([0.1, -0.05, 0.2])), [0.0, 0.0, 0.12]) @ tf.make_T(t=-centre)
        truth.T_tcp_board = Z
        Y0 = truth.cameras[fixed_names[0]]
        for g in range(n_groups):
            for _ in range(per_group):
                # board 0.55-0.75 m in front of the first fixed camera, facing it, tilted
                T_cam_board = tf.make_T(_rot(rng, 25) @ tf.exp_so3(np.array([0, 0, rng.uniform(-0.6, 0.6)])),
                                        [*rng.uniform(-0.06, 0.06, 2), rng.uniform(0.55, 0.75)])
                T_cam_board[:3, 3] -= T_cam_board[:3, :3] @ centre
                emit(g, s, Y0 @ T_cam_board @ tf.inv_T(Z))
                s += 1
    if pending:
        A_true, A_reported, truth.arm, truth.controller_arm, truth.robot_error_mm, qs = _real_arm(
            np.stack([A for _, _, A in pending]), robot_error_mm, robot_rng, factory_calibration)
        for (g, s, _), At, Ar in zip(pending, A_true, A_reported, strict=True):
            observe(g, s, At, Ar)
        joints = {s: q for (_, s, _), q in zip(pending, qs, strict=True)}
        robot = {"model": "UR5", "tcp_offset": [0.0] * 6}  # the flange is the TCP
        return Dataset(board=board, cameras=cams, views=views, samples=samples, source="synthetic", joints=joints,
                       robot=robot), truth
    return Dataset(board=board, cameras=cams, views=views, samples=samples, source="synthetic"), truth


def _real_arm(A: np.ndarray, error_mm: float, rng, factory: kinematics.ArmErrorModel | None = None):
    """The true and reported poses of a real arm asked for poses ``A`` (N, 4, 4), its error
    :data:`kinematics.UR5_TYPICAL_ERROR` scaled to an RMS TCP position error of ``error_mm``
    against the table its controller reports through (the nominal UR5's, or with ``factory`` a
    draw of that calibration on it): ``(A_true, A_reported, true parameters, the controller's
    parameters, realised RMS mm, joints (N, 6))``."""
    rng = np.random.default_rng(rng)
    arm_seed, noise_seed = rng.integers(2**63, size=2)
    table = kinematics.UR5 if factory is None else factory.perturb(kinematics.UR5, rng.integers(2**63))
    controller = kinematics.ArmKinematics(params=table)
    mount_inv = tf.inv_T(ARM_MOUNT)
    qs, near = [], _ARM_NEAR
    for k, T in enumerate(A):
        q = controller.ik(mount_inv @ T, near=near)
        if q is None:
            raise ValueError(f"sample {k}: the pose at {np.round(T[:3, 3], 3).tolist()} m is out of the simulated "
                             "UR5's reach; use robot_error_mm=0 for this geometry")
        qs.append(q)
        near = q
    qs = np.array(qs)
    A_controller = ARM_MOUNT @ kinematics.fk(qs, table)  # what the controller computes at the joints
    shape = kinematics.UR5_TYPICAL_ERROR
    target_ms = (error_mm * 1e-3) ** 2

    def kinematic_ms(k: float) -> tuple[float, kinematics.DHParameters, np.ndarray]:
        params = shape.scaled(k).perturb(table, np.random.default_rng(arm_seed))
        At = ARM_MOUNT @ kinematics.fk(qs, params)
        return float(np.mean(np.sum((At[:, :3, 3] - A_controller[:, :3, 3]) ** 2, axis=1))), params, At

    noise_ms = 3 * shape.translation_m**2  # per unit scale
    ms1, _, _ = kinematic_ms(1.0)
    k = math.sqrt(target_ms / (ms1 + noise_ms))
    ms_k, _, _ = kinematic_ms(k)  # the kinematic part is linear in k to first order: refine once
    k *= math.sqrt(target_ms / (ms_k + noise_ms * k * k))
    _, params, A_true = kinematic_ms(k)
    # the flange is the TCP; the asked-for pose is the controller's (removing the IK's ~1e-10 residual)
    A_true = A @ tf.inv_T(A_controller) @ A_true
    A_reported = shape.scaled(k).read(A, np.random.default_rng(noise_seed))
    rms = math.sqrt(float(np.mean(np.sum((A_reported[:, :3, 3] - A_true[:, :3, 3]) ** 2, axis=1))))
    return A_true, A_reported, params, table, rms * 1e3, qs


def _observe(cam, g, s, A, T_cam_board, P, intr, noise_px, rng, min_corners) -> View | None:
    from hybrid_handeye.calibrate.bundle import project_normalized

    pc = tf.transform_points(T_cam_board, P)
    if T_cam_board[2, 2] <= 0.05:  # board seen from behind or edge-on
        return None
    ok = pc[:, 2] > 0.05
    uv = project_normalized(pc[:, :2] / np.where(ok, pc[:, 2], 1.0)[:, None], intr.K, intr.dist)
    w, h = intr.size
    ok &= (uv[:, 0] >= 2) & (uv[:, 0] < w - 2) & (uv[:, 1] >= 2) & (uv[:, 1] < h - 2)
    if ok.sum() < min_corners:
        return None
    ids = np.nonzero(ok)[0]
    uv = uv[ids] + rng.normal(scale=noise_px, size=(len(ids), 2))
    return View(cam, g, s, A, ids, uv)


# ---------------------------------------------------------------------------------------------- images
def board_texture(board: BoardSpec, px_per_square: int = 48) -> tuple[np.ndarray, float, int]:
    """``(image, metres per pixel, margin px)``: the board's printed face (ChArUco markers or a
    plain chessboard), the board frame's origin at pixel edge ``(margin, margin)``."""
    from hybrid_handeye.calibrate.board import make_board

    margin = px_per_square // 2
    size = (board.squares[0] * px_per_square + 2 * margin, board.squares[1] * px_per_square + 2 * margin)
    if board.type == "charuco":
        img = make_board(board).generateImage(size, marginSize=margin, borderBits=1)
    else:
        img = np.full((size[1], size[0]), 255, np.uint8)
        for j in range(board.squares[1]):
            for i in range(board.squares[0]):
                if (i + j) % 2 == 0:
                    y0, x0 = margin + j * px_per_square, margin + i * px_per_square
                    img[y0:y0 + px_per_square, x0:x0 + px_per_square] = 0
    return img, board.square_length_m / px_per_square, margin


def render_view(board: BoardSpec, T_cam_board: np.ndarray, intr: CameraIntrinsics, blur_px: float = 0.5,
                noise_grey: float = 0.0, rng=None, texture=None, supersample: int = 2) -> np.ndarray:
    """Grey image of the board seen with pose ``T_cam_board`` through ``intr`` (distortion
    included): the ray of each of ``supersample`` x ``supersample`` points per pixel is
    intersected with the board plane, the board texture sampled there, and the samples averaged."""
    import cv2

    tex, mpp, margin = texture or board_texture(board)
    ss = max(1, int(supersample))
    w, h = intr.size[0] * ss, intr.size[1] * ss
    rays = _pixel_rays(intr, ss)
    R, t = T_cam_board[:3, :3], T_cam_board[:3, 3]
    # board plane z_b = 0: n . (p - t) = 0 with n = R[:, 2]; p = s * ray (elementwise: no BLAS)
    x, y = rays[:, 0], rays[:, 1]
    n = R[:, 2]
    denom = x * n[0] + y * n[1] + n[2]
    s = float(n @ t) / np.where(np.abs(denom) < 1e-12, 1e-12, denom)
    dx, dy, dz = x * s - t[0], y * s - t[1], s - t[2]
    bx = dx * R[0, 0] + dy * R[1, 0] + dz * R[2, 0]
    by = dx * R[0, 1] + dy * R[1, 1] + dz * R[2, 1]
    mx = (bx / mpp + margin - 0.5).reshape(h, w).astype(np.float32)
    my = (by / mpp + margin - 0.5).reshape(h, w).astype(np.float32)
    behind = (s <= 0).reshape(h, w)
    mx[behind] = -1e6
    img = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=255)
    if ss > 1:
        img = cv2.resize(img.astype(np.float32), intr.size, interpolation=cv2.INTER_AREA)
        img = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    if blur_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_px)
    if noise_grey > 0:
        rng = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        img = np.clip(img + rng.normal(scale=noise_grey, size=img.shape), 0, 255).astype(np.uint8)
    return img


_RAYS: dict = {}


def _pixel_rays(intr: CameraIntrinsics, ss: int = 1) -> np.ndarray:
    """Unit-depth ray ``(x, y, 1)`` of each of ``ss`` x ``ss`` sub-pixel sample points per pixel
    (row-major on the ``ss``-times finer grid), cached per intrinsics."""
    import cv2

    key = (tuple(intr.size), intr.K.tobytes(), np.asarray(intr.dist, dtype=float).tobytes(), ss)
    if key not in _RAYS:
        w, h = intr.size
        xs = (np.arange(w * ss, dtype=np.float64) + 0.5) / ss - 0.5
        ys = (np.arange(h * ss, dtype=np.float64) + 0.5) / ss - 0.5
        uu, vv = np.meshgrid(xs, ys)
        pix = np.stack([uu.ravel(), vv.ravel()], axis=1).reshape(-1, 1, 2)
        xn = cv2.undistortPoints(pix, intr.K, intr.dist, R=None, P=None,
                                 criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 20, 1e-10)).reshape(-1, 2)
        if len(_RAYS) > 4:
            _RAYS.clear()
        _RAYS[key] = np.column_stack([xn, np.ones(len(xn))])
    return _RAYS[key]


def true_board_pose(dataset: Dataset, truth: Truth, camera: str, sample: int) -> np.ndarray:
    """T_cam_board of ``camera`` in ``sample`` under the truth."""
    g, A = dataset.samples[sample]
    A = truth.T_base_tcp.get(sample, A)  # the true tool pose (the dataset holds the reported one)
    Tc = truth.cameras[camera]
    if truth.T_tcp_board is not None:
        return tf.inv_T(Tc) @ A @ truth.T_tcp_board
    if dataset.cameras[camera].mount == "wrist":
        return tf.inv_T(Tc) @ tf.inv_T(A) @ truth.T_base_board[g]
    return tf.inv_T(Tc) @ truth.T_base_board[g]


def rig_dict(dataset: Dataset, truth: Truth | None = None) -> dict:
    """A rig file (``rig.yaml`` contents) for the dataset's board and cameras (``true_pose`` when
    the truth is given)."""
    cams = {}
    for n, c in dataset.cameras.items():
        entry = {"mount": c.mount, "driver": "sim", "intrinsics": c.intrinsics.to_dict()}
        if truth is not None:
            entry["true_pose"] = truth.cameras[n].tolist()
        cams[n] = entry
    robot = {"driver": "sim"}
    if dataset.joints and dataset.robot.get("model"):  # the arm a capture folder with joints names
        robot |= {"model": dataset.robot["model"], "tcp_offset": list(dataset.robot.get("tcp_offset") or [0.0] * 6)}
    return {"board": dataset.board.to_dict(), "robot": robot, "cameras": cams}


def write_capture_folder(dataset: Dataset, truth: Truth, folder, pad: int = 4, fmt: str = "png", **render_kw):
    """A capture folder (docs/CONTRACT.md) with rendered images of every view in ``dataset`` (and
    the joint angles in samples.csv when the dataset has them)."""
    from pathlib import Path

    import cv2
    from hybrid_handeye.calibrate.samples_csv import write_samples_csv
    from hybrid_handeye.recordings.rig import rig_text

    folder = Path(folder)
    (folder / "images").mkdir(parents=True, exist_ok=True)
    (folder / "rig.yaml").write_text(rig_text(rig_dict(dataset)))
    write_samples_csv(folder / "samples.csv", dataset.samples, dataset.joints)
    tex = board_texture(dataset.board)
    render_kw["rng"] = np.random.default_rng(render_kw.get("rng"))  # fresh image noise in every view
    for v in dataset.views:
        d = folder / "images" / v.camera
        d.mkdir(exist_ok=True)
        img = render_view(dataset.board, true_board_pose(dataset, truth, v.camera, v.sample),
                          dataset.cameras[v.camera].intrinsics, texture=tex, **render_kw)
        cv2.imwrite(str(d / f"{v.sample:0{pad}d}.{fmt}"), img)
    return folder
