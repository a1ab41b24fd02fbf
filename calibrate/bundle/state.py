"""The bundle adjustment's unknowns, their values at one point of the solve: every camera's pose,
every board pose, the intrinsics and, with errors in variables, each sample's true arm pose and the
arm's kinematic corrections. calibrate/bundle/problem.py lays them out in its parameter vector.
"""

from __future__ import annotations


class State:
    def __init__(self, cams, boards, intr, tcp=None, kin=None):
        self.cams = cams  # name -> 4x4
        self.boards = boards  # group or "tool" -> 4x4
        self.intr = intr  # name -> CameraIntrinsics
        self.tcp = tcp if tcp is not None else {}  # sample -> estimated true T_base_tcp (errors in variables)
        self.kin = kin  # the estimated DH corrections (calibrate/bundle/kinematic.py), None: not estimated

    def copy_state(self):
        return State({k: v.copy() for k, v in self.cams.items()}, {k: v.copy() for k, v in self.boards.items()},
                      dict(self.intr), {k: v.copy() for k, v in self.tcp.items()},
                      None if self.kin is None else self.kin.copy())

    def drop_unobserved(self, views, active) -> None:
        keys = {("tool" if "tool" in self.boards else v.group) for v, a in zip(views, active) if a}
        for k in list(self.boards):
            if k not in keys:
                del self.boards[k]
