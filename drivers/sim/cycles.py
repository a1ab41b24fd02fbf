"""The simulated arm's state on a controller's cycle grid (:class:`CycleTable`), for the emulated
controller's RTDE stream: a UR controller samples its arm once per 2 ms cycle and stamps each
package with that cycle's time, so the arm is evaluated at ``k x CYCLE_S``, a chunk of cycles at
a time in one batched forward kinematics (a package then costs a row look-up, not a kinematics
pass: the stream keeps its rate on a loaded machine), with one reading (its noise) per cycle."""

from __future__ import annotations

import math

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.kinematics import fk

CYCLE_S = 0.002  # a 500 Hz controller's cycle (a CB3's 125 Hz stream takes every fourth)
CHUNK = 32  # cycles computed at once (64 ms of the arm's time)
DT_S = 1e-3  # the central difference for joint speeds and the TCP twist


class CycleTable:
    """Rows of RTDE values (actual_q, actual_qd, actual_TCP_pose, actual_TCP_speed) for the
    arm at rest or along one :class:`drivers.sim.motion.Motion`, on the cycle grid.
    ``kin`` is the controller's table, ``read(T, rng)`` its reading noise."""

    def __init__(self, kin, read, rng):
        self.kin, self.read, self.rng = kin, read, rng
        self._key: tuple | None = None
        self._k0 = 0
        self._rows: tuple = (np.zeros(0),) * 5  # the chunk's times, joints, joint speeds, poses, twists

    def values(self, now: float, motion, q_rest: np.ndarray) -> dict:
        """The values at the latest cycle at or before ``now`` (its time is ``timestamp``)."""
        k = math.floor(now / CYCLE_S + 1e-9)
        key = ("rest", q_rest.tobytes()) if motion is None else (id(motion), motion.t0, motion.rate, motion.tau0)
        if key != self._key or not self._k0 <= k < self._k0 + len(self._rows[0]):
            self._fill(key, k, motion, q_rest)
        ts, qs, qd, poses, twist = self._rows
        i = k - self._k0
        q, v, pose, speed = qs[i].tolist(), qd[i].tolist(), poses[i].tolist(), twist[i].tolist()
        return {"timestamp": float(ts[i]), "actual_q": q, "actual_qd": v, "actual_TCP_pose": pose,
                "actual_TCP_speed": speed, "target_q": q, "target_qd": v, "target_TCP_pose": pose,
                "target_TCP_speed": speed}

    def _fill(self, key: tuple, k0: int, motion, q_rest: np.ndarray) -> None:
        ts = (k0 + np.arange(CHUNK)) * CYCLE_S
        if motion is None:
            qs = np.broadcast_to(q_rest, (CHUNK, 6))
            Ts = np.broadcast_to(fk(q_rest[None], self.kin.params)[0] @ self.kin.T_flange_tcp, (CHUNK, 4, 4))
            qd = twist = np.zeros((CHUNK, 6))
        else:
            q3 = _joints(motion, np.concatenate([ts, ts - DT_S, ts + DT_S]))
            T3 = fk(q3, self.kin.params) @ self.kin.T_flange_tcp
            qs, Ts, (qa, qb), (Ta, Tb) = q3[:CHUNK], T3[:CHUNK], q3[CHUNK:].reshape(2, CHUNK, 6), \
                T3[CHUNK:].reshape(2, CHUNK, 4, 4)
            qd = (qb - qa) / (2 * DT_S)
            turn = tf.log_so3(Tb[:, :3, :3] @ np.swapaxes(Ta[:, :3, :3], 1, 2))
            twist = np.concatenate([Tb[:, :3, 3] - Ta[:, :3, 3], turn], axis=1) / (2 * DT_S)
        read = self.read(np.array(Ts), self.rng)  # one reading per cycle
        poses = np.concatenate([read[:, :3, 3], tf.log_so3(read[:, :3, :3])], axis=1)
        self._rows = (ts, qs, qd, poses, twist)  # a row's values are built when it is asked for
        self._key, self._k0 = key, k0


def _joints(motion, ts: np.ndarray) -> np.ndarray:
    """The motion's joints at the times ``ts`` (n,) -> (n, 6), as ``motion.joints_at`` each."""
    s = np.array([motion.s_at(float(t)) for t in ts])
    return np.stack([np.interp(s, motion.s_samples, motion.q_samples[:, j]) for j in range(6)], axis=1)
