"""The rig file (``rig.yaml``): board, cameras, robot and session settings.

The fixed keys are in docs/CONTRACT.md; everything else has defaults here so that a
simulated rig file with only ``board``, ``robot: {driver: sim}`` and the cameras runs.
``Rig.raw`` keeps the parsed YAML so drivers (which import nothing from this package) are
handed plain dictionaries: ``rig.raw["robot"]``, ``rig.raw["cameras"][name]``. The board and
the intrinsics are the ground floor's types (:mod:`hybrid_handeye.board_geometry`,
:mod:`hybrid_handeye.intrinsics`).
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml
from hybrid_handeye import intrinsics
from hybrid_handeye import transforms as tf
from hybrid_handeye.board_geometry import BoardSpec, parse_board
from hybrid_handeye.input_file import read_text
from hybrid_handeye.intrinsics import CameraIntrinsics
from hybrid_handeye.recordings.errors import RigFileError
from hybrid_handeye.settings import gather, parse_section, problems_of, raise_all, setting
from hybrid_handeye.yaml_text import duplicate_keys, load_mapping, locate_all

MOUNTS = ("wrist", "fixed")


@dataclass(frozen=True)
class CameraSpec:
    name: str
    mount: str  # wrist | fixed
    driver: str = "sim"
    intrinsics: CameraIntrinsics | None = None
    true_pose: np.ndarray | None = None  # simulated rigs only: T_tcp_cam or T_base_cam
    raw: dict = field(default_factory=dict)

    @property
    def parent(self) -> str:
        return "tcp" if self.mount == "wrist" else "base"


@dataclass(frozen=True)
class Rig:
    board: BoardSpec
    cameras: dict[str, CameraSpec]
    raw: dict
    path: Path | None = None

    @property
    def robot(self) -> dict:
        return self.raw.get("robot") or {}

    def section(self, key: str) -> dict:
        """A settings section (``motion``, ``plan``, ``capture``, ...) or ``{}``."""
        value = self.raw.get(key) or {}
        if not isinstance(value, dict):
            raise RigFileError(f"{self._where()}: '{key}' must be a mapping of settings, got {value!r}.")
        return value

    @property
    def is_simulated(self) -> bool:
        return self.robot.get("driver", "sim") == "sim"

    def wrist_cameras(self) -> list[str]:
        return [n for n, c in self.cameras.items() if c.mount == "wrist"]

    def fixed_cameras(self) -> list[str]:
        return [n for n, c in self.cameras.items() if c.mount == "fixed"]

    def to_yaml(self) -> str:
        return rig_text(self.raw)

    def _where(self) -> str:
        return f"rig file {self.path}" if self.path else "rig file"


def rig_text(raw: dict) -> str:
    """A rig file's text for the plain mapping ``raw`` (keys in their order); :func:`parse_rig`
    reads it back."""
    return yaml.safe_dump(raw, sort_keys=False)


def load_rig(path: str | Path) -> Rig:
    path = Path(path)
    text = read_text(path, f"rig file {path}", "Give the path of a rig YAML file (see examples/sim_rig.yaml).",
                     RigFileError)
    return parse_rig(text, path)


def parse_rig(text: str | dict, path: Path | None = None) -> Rig:
    """The rig file ``text`` (or its parsed mapping); raises one :class:`RigFileError` naming
    every problem of the board, the cameras, the robot section and every key given twice, each
    with its line when ``text`` is the file's text (:func:`rig_file_error`). The error keeps the
    parsed mapping as ``raw`` (None when the text is no YAML mapping), so that a session's checks
    can add their problems to the same report (``acquire.settings.load_session_rig``)."""
    where = f"rig file {path}" if path else "rig file"
    if isinstance(text, dict):
        raw, duplicates = copy.deepcopy(text), []
    else:
        duplicates = duplicate_keys(text, where)
        raw = load_mapping(text, where, RigFileError, "'board' and 'cameras' keys")
    cams_raw = raw.get("cameras")

    def no_cameras():
        raise RigFileError(f"{where}: 'cameras' must map camera names to settings "
                           "(at least one camera with 'mount: wrist' or 'mount: fixed').")

    def robot():
        if raw.get("robot") is not None and not isinstance(raw.get("robot"), dict):
            raise RigFileError(f"{where}: 'robot' must be a mapping such as {{driver: sim}}.")

    # every key given twice, the board's, every camera's and the robot's problems are reported together
    parsers = {"duplicate keys": lambda: raise_all([RigFileError(d) for d in duplicates], where, RigFileError),
               "board": lambda: parse_board(raw.get("board"), where, RigFileError), "robot": robot}
    if not isinstance(cams_raw, dict) or not cams_raw:
        parsers["cameras"] = no_cameras
    else:
        parsers.update({f"camera {name}": (lambda n=str(name), c=c: _parse_camera(n, c, where))
                        for name, c in cams_raw.items()})
    try:
        parsed = gather(parsers, where, RigFileError, (RigFileError,))
    except RigFileError as exc:
        error = rig_file_error([exc], where, text if isinstance(text, str) else None)
        error.raw = raw
        raise error from None
    cameras = {k.removeprefix("camera "): v for k, v in parsed.items() if k.startswith("camera ")}
    return Rig(board=parsed["board"], cameras=cameras, raw=raw, path=path)


def rig_file_error(errors: list[BaseException], where: str, text: str | None, error=RigFileError) -> Exception:
    """One ``error`` listing every problem of ``errors`` (each may stand for several,
    :func:`settings.problems_of`), opened by ``where`` (the file) and, with the file's ``text``,
    by the line of the key it names (:func:`yaml_text.locate_all`)."""
    problems = locate_all([p for exc in errors for p in problems_of(exc)], where, text)
    try:
        raise_all([error(p) for p in problems], where, error)
    except error as exc:
        return exc
    raise ValueError("rig_file_error: no problem to report")


def parse_intrinsics(d, where: str) -> CameraIntrinsics:
    """A ``{size, K, dist}`` mapping as :class:`CameraIntrinsics`; raises :class:`RigFileError`."""
    return intrinsics.parse_intrinsics(d, where, RigFileError)


def _parse_camera(name: str, c, where: str) -> CameraSpec:
    w = f"{where}: camera '{name}'"
    if not isinstance(c, dict):
        raise RigFileError(f"{w} must be a mapping with at least 'mount: wrist' or 'mount: fixed'.")
    mount = c.get("mount")
    if mount not in MOUNTS:
        raise RigFileError(f"{w}: mount is {mount!r}; use 'wrist' (moves with the tcp) or 'fixed'.")
    intr = parse_intrinsics(c["intrinsics"], w) if c.get("intrinsics") is not None else None
    true_pose = None
    if c.get("true_pose") is not None:
        try:
            true_pose = tf.parse_rigid(c["true_pose"])
        except ValueError as exc:
            raise RigFileError(f"{w}: true_pose {exc}; it must be a 4x4 rigid transform in metres, e.g. "
                               f"[[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]] (got "
                               f"{c['true_pose']!r:.80}).") from None
    driver = str(c.get("driver", "sim"))
    if driver == "sim" and intr is None:
        raise RigFileError(f"{w}: simulated cameras need 'intrinsics' (size, K, dist).")
    return CameraSpec(name=name, mount=mount, driver=driver, intrinsics=intr, true_pose=true_pose, raw=c)


# ---------------------------------------------------------------------------------------------- bag rigs
@dataclass(frozen=True)
class BagCamera:
    """A ``cameras.<name>`` entry of a rig file given with a ROS 2 bag: which image topic is the
    camera and, where the bag's TF tree does not tell, how it is mounted."""

    topic: str = setting(help="the camera's image topic, e.g. /wrist/image_raw")
    mount: str | None = setting(None, choices=MOUNTS)
    camera_info: str | None = setting(None, help="its CameraInfo topic (default: beside the image topic)")
    intrinsics: dict | None = None  # {size, K, dist}: instead of the bag's CameraInfo


@dataclass(frozen=True)
class BagRig:
    """A rig file for a ROS 2 bag: the board (required; a bag cannot know it), the cameras
    (optional: topic, mount) and the robot section (model, kinematic accuracy) as given."""

    board: BoardSpec
    cameras: dict[str, BagCamera]
    intrinsics: dict[str, CameraIntrinsics]
    robot: dict
    path: Path | None = None


def load_bag_rig(path: str | Path) -> BagRig:
    """The rig file given with a bag (``board`` alone is enough); raises RigFileError."""
    path = Path(path)
    where = f"rig file {path}"
    text = read_text(path, where, "A bag needs a rig file with at least the board "
                     "(board: {type: charuco, squares: [7, 5], square_length_m: 0.04, ...}).", RigFileError)
    raw = load_mapping(text, where, RigFileError, "a 'board' section")
    cams_raw = raw.get("cameras") or {}

    def cameras():
        if not isinstance(cams_raw, dict):
            raise RigFileError(f"{where}: 'cameras' must map camera names to {{topic, mount}}.")
        return gather({str(n): (lambda n=n, c=c: _bag_camera(n, c, where)) for n, c in cams_raw.items()},
                      where, RigFileError, (RigFileError,))

    def robot():
        if not isinstance(raw.get("robot") or {}, dict):
            raise RigFileError(f"{where}: 'robot' must be a mapping such as {{model: UR5e}}.")
        return raw.get("robot") or {}

    duplicates = [RigFileError(d) for d in duplicate_keys(text, where)]
    try:  # every key given twice, the board's, each camera's and the robot's problems together
        parsed = gather({"duplicate keys": lambda: raise_all(duplicates, where, RigFileError),
                         "board": lambda: parse_board(raw.get("board"), where, RigFileError),
                         "cameras": cameras, "robot": robot}, where, RigFileError, (RigFileError,))
    except RigFileError as exc:
        raise rig_file_error([exc], where, text) from None
    cams = {n: cam for n, (cam, _) in parsed["cameras"].items()}
    intr = {n: i for n, (_, i) in parsed["cameras"].items() if i is not None}
    return BagRig(board=parsed["board"], cameras=cams, intrinsics=intr, robot=parsed["robot"], path=path)


def _bag_camera(name, c, where: str) -> tuple[BagCamera, CameraIntrinsics | None]:
    cam = parse_section(BagCamera, c, where, error=RigFileError, prefix=f"cameras.{name}.")
    if cam.intrinsics is None:
        return cam, None
    return cam, parse_intrinsics(cam.intrinsics, f"{where}: camera '{name}'")


__all__ = ["BagCamera", "BagRig", "BoardSpec", "CameraIntrinsics", "CameraSpec", "Rig", "load_bag_rig", "load_rig",
           "parse_intrinsics", "parse_rig"]
