"""The simulated operator: moves the board between groups (and can hand-guide the arm).

``place_board(group_index)`` picks a new board pose for a group, placed so that

- every fixed camera sees the whole board inside its image (3% margin) at <= 50 deg, spanning at
  least ``min_fixed_fill`` of the image,
- every wrist camera can see it straight on from a reachable TCP pose (after the first group:
  near the start joints, which the factory sets facing the first board),
- every fixed camera's detector finds it there: first the detector's own limits on the projected
  board (a marker's bit cell at least :data:`MIN_CELL_PX` pixels and 2.5 blur sigmas wide, a
  chessboard square at least :data:`MIN_SQUARE_PX`; the viewing angle above), then, for a
  placement that passes everything else, the camera's render of it detected with OpenCV's own
  ChArUco (or chessboard) detector, at least :data:`DETECTED_SHARE` of the corners found;
- its orientation differs from the previous groups' as much as the candidates allow.

The same group index returns the same pose (placing is idempotent per group) until the session
asks again with a higher ``attempt``: then the board goes elsewhere. Candidates are
drawn first as for the example cell (about 45% of a fixed camera's image, facing between it and
the wrist camera at the start pose), then, for any other layout, anywhere along a fixed
camera's view (cycling through the fixed cameras by group) where the arm reaches, facing
between that camera, the arm and up; without fixed cameras, in front of the wrist camera at
the start pose; without simulated cameras the board stays where it is. When no candidate meets
every constraint, the error counts which ones failed (not reachable, not in view of camera X,
too small in camera X, ...).

Settings (rig file ``robot.sim.operator`` section, all optional; :class:`SimOperatorSettings`):
``seed``, ``min_rotation_deg`` (15), ``max_tilt_deg`` (35), ``candidates`` (400),
``max_joint_change_rad`` (2.0: how far from the start joints a wrist view may be),
``min_fixed_fill`` (0.1: the smallest share of a fixed camera's image the board may span).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

import numpy as np
from hybrid_handeye.drivers.errors import DriverError
from hybrid_handeye.drivers.sim.world import SimWorld, look_rotation
from hybrid_handeye.settings import parse_section, setting

MAX_FIXED_ANGLE_DEG = 50.0  # the board seen at most this far from straight on by a fixed camera
FEASIBLE_ENOUGH = 5  # candidates that meet every constraint, to pick the most varied from
MIN_CELL_PX = 2.0  # a ChArUco marker's smallest bit cell, in pixels (measured: under it OpenCV finds next to none)
MIN_SQUARE_PX = 10.0  # a chessboard square, in pixels
DETECTED_SHARE = 0.6  # of the board's corners the detector must find in a fixed camera's render


def _angle_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    c = (np.trace(Ra @ Rb.T) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def _random_tilt(rng, axis: np.ndarray, lo_deg: float, hi_deg: float) -> np.ndarray:
    """``axis`` turned by a random angle in [lo, hi] deg towards a random direction."""
    R0 = look_rotation(axis)
    tilt = np.radians(rng.uniform(lo_deg, hi_deg))
    az = rng.uniform(0, 2 * np.pi)
    local = np.array([np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), np.cos(tilt)])
    return R0 @ local


@dataclass(frozen=True)
class SimOperatorSettings:
    """The rig file's ``robot.sim.operator`` section (see the module docstring)."""

    seed: int = setting(1, lo=0)
    min_rotation_deg: float = setting(15.0, lo=0)
    max_tilt_deg: float = setting(35.0, lo=0)
    candidates: int = setting(400, lo=0)
    max_joint_change_rad: float = setting(2.0, lo=0, lo_open=True)
    min_fixed_fill: float = setting(0.1, lo=0, hi=1, lo_open=True)

    @classmethod
    def from_section(cls, section, seed: int) -> SimOperatorSettings:
        """``robot.sim.operator`` (``seed`` defaults to the given one); raises :class:`DriverError`."""
        return parse_section(cls, section, "rig file", error=DriverError, prefix="robot.sim.operator.",
                             base=cls(seed=seed))


class SimOperator:
    def __init__(self, world: SimWorld, settings: SimOperatorSettings = SimOperatorSettings()):
        self.world = world
        self.settings = settings
        self.rng = np.random.default_rng(settings.seed)
        self.placements: dict[int, np.ndarray] = {}
        self._attempts: dict[int, int] = {}  # group -> the last placement attempt asked for
        self._board_detector = None  # OpenCV's, built on first use

    # ------------------------------------------------------------------ board
    def place_board(self, group_index: int, suggestion: np.ndarray | None = None, attempt: int = 0) -> np.ndarray:
        """Move the board for group ``group_index``; returns T_base_board (also set in the world).
        ``suggestion``: a T_base_board the session suggests, followed when it meets the operator's
        constraints (the fixed cameras see it whole, the wrist camera can face it), else ignored.
        ``attempt`` > 0: the session did not see the last placement well (the wrist camera could not
        be turned to it, say), so the board goes somewhere else, as a person would put it."""
        g = int(group_index)
        if attempt > self._attempts.get(g, 0):
            self._attempts[g] = attempt
            self.placements.pop(g, None)
            suggestion = None  # the suggestion was the pose just refused
        if g not in self.placements and suggestion is not None:
            T = np.asarray(suggestion, dtype=float)
            if self._fixed_problem(T) is None and self._wrist_problem(T, first=False) is None:
                self.placements[g] = T.copy()
        if g not in self.placements:
            self.placements[g] = self._choose(g)
        self.world.set_board_pose(self.placements[g])
        return self.placements[g].copy()

    def _wrist_problem(self, T_base_board: np.ndarray, first: bool) -> str | None:
        """None when every wrist camera can see the board straight on from a reachable TCP pose
        (the first placement only has to be reachable: the arm starts facing it), else why not."""
        w = self.world
        kin = w.robot.kin
        for name in w.camera_names("wrist"):
            # cheap first: the straight-on view point must lie within the arm's outermost reach
            p = kin.params
            reach = (abs(p.a[1]) + abs(p.a[2]) + p.d[3] + p.d[4] + p.d[5] + np.linalg.norm(kin.tcp_offset[:3])
                     + np.linalg.norm(w.cameras[name].true_pose[:3, 3]))
            eye = w.board_centre_base(T_base_board) - w.fill_distance(name) * T_base_board[:3, 2]
            if np.linalg.norm(eye - [0.0, 0.0, p.d[0]]) > reach:
                return f"not reachable by the arm for wrist camera '{name}'"
            try:
                T_tcp = w.suggest_tcp_for_board(name, T_base_board, near_joints=w.home_joints)
            except DriverError:
                return f"not reachable by the arm for wrist camera '{name}'"
            q = w.robot.kin.ik(T_tcp, near=w.home_joints)
            if q is None:
                return f"not reachable by the arm for wrist camera '{name}'"
            if not first and np.max(np.abs(q - w.home_joints)) > self.settings.max_joint_change_rad:
                return (f"too far from the start joints for wrist camera '{name}' "
                        f"(robot.sim.operator.max_joint_change_rad {self.settings.max_joint_change_rad:g})")
        return None

    def _fixed_problem(self, T_base_board: np.ndarray) -> str | None:
        """None when every fixed camera sees the whole board, at <= 50 deg, filling at least
        ``min_fixed_fill`` of its image; else which constraint fails in which camera."""
        w = self.world
        for n in w.camera_names("fixed"):
            T = w.T_camera_board(n, T_base_board=T_base_board)
            i = w.cameras[n].intrinsics()
            if not w.facing(T):
                return f"not in view of camera '{n}' (it sees the back of the board)"
            uv, ok = w.project(n, w.board.outline(), T, 0.03 * min(i.width, i.height))
            if not ok.all():
                return f"not in view of camera '{n}' (not whole inside its image)"
            if w.view_angle_deg(n, T_base_board=T_base_board) > MAX_FIXED_ANGLE_DEG:
                return f"turned more than {MAX_FIXED_ANGLE_DEG:g} deg away from camera '{n}'"
            small = self._too_small(n, T)
            if small:
                return small
            fill = max(np.ptp(uv[:, 0]) / i.width, np.ptp(uv[:, 1]) / i.height)
            if fill < self.settings.min_fixed_fill:
                return (f"too small in camera '{n}' (under {self.settings.min_fixed_fill:.0%} of its image: "
                        "robot.sim.operator.min_fixed_fill)")
        return None

    def _too_small(self, name: str, T_cam_board: np.ndarray) -> str | None:
        """Why camera ``name``'s detector cannot resolve the board at ``T_cam_board`` (its limits:
        the smallest marker bit cell or chessboard square in pixels), or None."""
        w = self.world
        spec = w.board
        nx, ny = spec.inner_corners
        uv, _ = w.project(name, spec.corner_points(), T_cam_board)
        grid = uv.reshape(ny, nx, 2)
        steps = [np.linalg.norm(np.diff(grid, axis=a), axis=-1).min() for a in (0, 1) if grid.shape[a] > 1]
        square_px = float(min(steps)) if steps else 0.0
        blur = w.cameras[name].sim.blur_sigma_px
        if spec.type == "charuco":
            cell = square_px * spec.marker_length_m / spec.square_length_m / (_marker_bits(spec.dictionary) + 2)
            need = max(MIN_CELL_PX, 2.5 * blur)
            if cell < need:
                return f"too small in camera '{name}' for its detector (marker bit cells under {need:.1f} px)"
        elif square_px < (need := max(MIN_SQUARE_PX, 5 * blur)):
            return f"too small in camera '{name}' for its detector (squares under {need:.0f} px)"
        return None

    def _detect_problem(self, T_base_board: np.ndarray) -> str | None:
        """None when every fixed camera's render of the board at ``T_base_board``, detected with
        OpenCV's own detector, gives at least :data:`DETECTED_SHARE` of the corners; else which not."""
        w = self.world
        total = len(w.board.corner_points())
        for n in w.camera_names("fixed"):
            img = w.cameras[n].renderer().render(w.T_camera_board(n, T_base_board=T_base_board),
                                                 w.board_illumination(T_base_board))
            found = int(self._detector()(img))
            if found < DETECTED_SHARE * total:
                return f"not found by the detector in camera '{n}' ({found} of {total} corners)"
        return None

    def _detector(self):
        if self._board_detector is None:
            self._board_detector = _make_detector(self.world.board)
        return self._board_detector

    def _fill(self, T_base_board: np.ndarray) -> float:
        """The smallest share of a fixed camera's image the board spans (1 without fixed cameras)."""
        w = self.world
        fills = [1.0]
        for n in w.camera_names("fixed"):
            i = w.cameras[n].intrinsics()
            uv, _ = w.project(n, w.board.outline(), w.T_camera_board(n, T_base_board=T_base_board))
            fills.append(max(np.ptp(uv[:, 0]) / i.width, np.ptp(uv[:, 1]) / i.height))
        return float(min(fills))

    def _fill_distance(self, name: str, fill: float) -> float:
        """Distance at which the board (with its margin) spans ``fill`` of camera ``name``'s image."""
        w = self.world
        i = w.cameras[name].intrinsics()
        bw, bh = (x + 2 * w.sim_board.margin_m for x in w.board.size_m)
        return float(min(i.K[0, 0] * bw / (fill * i.width), i.K[1, 1] * bh / (fill * i.height)))

    def _candidate(self, g: int, wide: bool = True) -> np.ndarray:
        """A board pose to try. ``wide=False``: the example layout's law (the board filling about 45 %
        of a fixed camera's image, facing between it and the wrist camera at the start pose);
        ``wide``: anywhere along the fixed camera's view where the board is big enough, facing
        between that camera, the arm and up (for any layout)."""
        w = self.world
        fixed = w.camera_names("fixed")
        wrist = w.camera_names("wrist")
        T_tcp_home = w.robot.kin.fk(w.home_joints)
        if fixed:
            ref = fixed[g % len(fixed)]
            T_ref = w.T_base_camera(ref)
            i = w.cameras[ref].intrinsics()
            # a line of sight through the central part of the image, at a distance where the board
            # fills up to 60 % of the image (wherever the arm reaches)
            half = 0.25 if wide else 0.2
            x = self.rng.uniform(-half, half) * i.width / i.K[0, 0]
            y = self.rng.uniform(-half, half) * i.height / i.K[1, 1]
            ray = T_ref[:3, :3] @ (np.array([x, y, 1.0]) / np.linalg.norm([x, y, 1.0]))
            if wide:
                # out to a third of the smallest fill: when only such places are in reach, the
                # failure says "too small", not only "not reachable"
                near, far = (self._fill_distance(ref, f) for f in (0.6, self.settings.min_fixed_fill / 3))
                d = np.exp(self.rng.uniform(np.log(near), np.log(far)))
            else:
                d = w.fill_distance(ref, fill=0.45) * self.rng.uniform(0.85, 1.25)
            centre = T_ref[:3, 3] + d * ray
            towards = -ray
            if wrist and not wide:
                to_wrist = w.T_base_camera(wrist[0], T_base_tcp=T_tcp_home)[:3, 3] - centre
                towards = towards + to_wrist / np.linalg.norm(to_wrist)
            elif wrist:  # face between the fixed camera and where the arm can come from
                to_arm = np.array([0.0, 0.0, 0.35]) - centre  # the shoulder, roughly
                to_arm = to_arm / np.linalg.norm(to_arm)
                up = np.array([0.0, 0.0, 1.0])
                a, b = self.rng.uniform(0.0, 1.0, 2)
                towards = towards + a * to_arm + b * up
        else:
            ref = wrist[0]
            T_ref = w.T_base_camera(ref, T_base_tcp=T_tcp_home)
            d = w.fill_distance(ref) * self.rng.uniform(0.9, 1.2)
            centre = T_ref[:3, 3] + d * T_ref[:3, 2] + self.rng.uniform(-0.05, 0.05, 3)
            towards = -T_ref[:3, 2]
        towards = towards / np.linalg.norm(towards)
        facing = _random_tilt(self.rng, towards, 0.0 if wide else 8.0, self.settings.max_tilt_deg)  # printed side
        R = look_rotation(-facing, roll=self.rng.uniform(0, 2 * np.pi))  # board z points into the board
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = centre - R @ w.board.centre()
        return T

    def _choose(self, g: int) -> np.ndarray:
        if not self.world.camera_names():  # no simulated camera (real cameras on the simulated robot):
            return self.world.T_base_board.copy()  # nothing to place the board for
        previous = [T[:3, :3] for k, T in sorted(self.placements.items()) if k != g]

        def diversity(T):
            return min((_angle_deg(T[:3, :3], R) for R in previous), default=180.0)

        # the example layout's law first (up to 60 poses the fixed cameras see, the most varied
        # one the wrist camera can reach) ...
        seen = []
        for _ in range(self.settings.candidates):
            T = self._candidate(g, wide=False)
            if self._fixed_problem(T) is None:
                seen.append((diversity(T), T))
                if len(seen) >= 60:
                    break
        for _, T in sorted(seen, key=lambda p: -p[0])[:20]:
            if self._wrist_problem(T, first=False) is None and self._detect_problem(T) is None:
                return T
        # ... then anywhere the fixed cameras see the board and the arm reaches it
        first = not previous
        feasible: list[tuple[float, float, np.ndarray]] = []
        problems: Counter[str] = Counter()
        for _ in range(self.settings.candidates):
            T = self._candidate(g)
            why = self._fixed_problem(T) or self._wrist_problem(T, first) or self._detect_problem(T)
            if why is not None:
                problems[why] += 1
                continue
            feasible.append((min(diversity(T), 2 * self.settings.min_rotation_deg), self._fill(T), T))
            if len(feasible) >= FEASIBLE_ENOUGH:
                break
        if feasible:  # varied enough from the earlier groups, then the largest in the fixed cameras
            return max(feasible, key=lambda p: p[:2])[2]
        worst = "; ".join(f"{n} of {self.settings.candidates} {why}" for why, n in problems.most_common(3))
        raise DriverError(f"the simulated operator found no board pose for group {g} that every fixed camera sees "
                          f"whole and the arm can show the wrist camera ({worst or 'no candidates tried'}). Check "
                          "the cameras' true_pose and intrinsics in the rig file: a fixed camera must look at a part "
                          "of the cell the arm reaches.")

    # ------------------------------------------------------------------ arm
    def hand_guide(self, T_base_tcp: np.ndarray) -> np.ndarray:
        """Drag the arm by hand to a TCP pose (the robot must be in freedrive); returns the joints."""
        return self.world.robot.drag_to(T_base_tcp)


def _marker_bits(dictionary: str) -> int:
    """The side of a dictionary's markers in bits (``DICT_5X5_100`` -> 5, AprilTag 36h11 -> 6)."""
    import re

    m = re.search(r"(\d+)X\d+", dictionary)
    if m:
        return int(m.group(1))
    m = re.search(r"(16|25|36)h", dictionary)
    return {"16": 4, "25": 5, "36": 6}[m.group(1)] if m else 5


def _make_detector(spec):
    """OpenCV's detector for the board ``spec``: an image -> the number of corners it finds."""
    import cv2

    if spec.type == "charuco":
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, spec.dictionary))
        board = cv2.aruco.CharucoBoard(tuple(int(v) for v in spec.squares), float(spec.square_length_m),
                                       float(spec.marker_length_m), d)
        board.setLegacyPattern(bool(spec.legacy_pattern))
        detector = cv2.aruco.CharucoDetector(board)
        return lambda img: 0 if (ids := detector.detectBoard(img)[1]) is None else len(ids)
    size = tuple(int(v) for v in spec.inner_corners)

    def chessboard(img) -> int:
        ok, _ = cv2.findChessboardCorners(img, size, cv2.CALIB_CB_ADAPTIVE_THRESH + cv2.CALIB_CB_NORMALIZE_IMAGE)
        return size[0] * size[1] if ok else 0

    return chessboard
