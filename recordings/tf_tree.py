"""A ROS TF tree as a bag records it (``/tf`` and ``/tf_static``): each child frame's transform
from its parent, static or as a time series, looked up between any two frames at any time
(translations linear, rotations slerp between the two nearest stamps of every edge).

Times are integer nanoseconds; quaternions ``[x, y, z, w]`` as ROS sends them.
"""

from __future__ import annotations

from array import array
from dataclasses import dataclass, field

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.recordings.errors import RecordingError

MAX_EXTRAPOLATION_NS = 50_000_000  # a lookup may reach this far past an edge's first or last stamp


@dataclass
class _Edge:
    parent: str
    static: bool
    # packed machine numbers, not Python objects: a long bag's 500 Hz TF takes 64 bytes a transform
    times: array = field(default_factory=lambda: array("q"))  # ns (dynamic edges)
    values: array = field(default_factory=lambda: array("d"))  # tx, ty, tz, qx, qy, qz, qw per stamp
    arrays: tuple | None = None  # (times (N,), translations (N,3), quaternions (N,4)) once frozen

    def frozen(self):
        if self.arrays is None:
            times = np.frombuffer(self.times, dtype=np.int64) if len(self.times) else np.zeros(0, np.int64)
            order = np.argsort(times, kind="stable")
            t = times[order]
            v = np.frombuffer(self.values, dtype=float).reshape(-1, 7)[order]
            q = v[:, 3:] / np.linalg.norm(v[:, 3:], axis=1, keepdims=True)
            # one hemisphere along the series, so that neighbours interpolate the short way
            flip = np.concatenate([[1.0], np.sign(np.sum(q[1:] * q[:-1], axis=1))])
            q = q * np.cumprod(np.where(flip == 0, 1.0, flip))[:, None]
            self.arrays = (t, v[:, :3], q)
        return self.arrays


class TfTree:
    """Transforms added one message at a time (:meth:`add`), looked up with :meth:`lookup`."""

    def __init__(self):
        self._edges: dict[str, _Edge] = {}

    def add(self, parent: str, child: str, stamp_ns: int, translation, rotation_xyzw, static: bool) -> None:
        parent, child = parent.lstrip("/"), child.lstrip("/")
        edge = self._edges.get(child)
        if edge is None or edge.parent != parent or edge.static != static:
            edge = self._edges[child] = _Edge(parent=parent, static=static)
        value = (*map(float, translation), *map(float, rotation_xyzw))
        if static:  # the latest static transform of a frame holds
            edge.times, edge.values = array("q", [0]), array("d", value)
        else:
            edge.times.append(int(stamp_ns))
            edge.values.extend(value)
        edge.arrays = None

    # --- the tree --------------------------------------------------------------------------------
    def frames(self) -> list[str]:
        names = set(self._edges)
        names.update(e.parent for e in self._edges.values())
        return sorted(names)

    def has_frame(self, frame: str) -> bool:
        return frame.lstrip("/") in self._edges or any(e.parent == frame.lstrip("/") for e in self._edges.values())

    def ancestors(self, frame: str) -> list[str]:
        """``frame``, its parent, its parent's parent, ... up to the root."""
        chain, f = [frame.lstrip("/")], frame.lstrip("/")
        while f in self._edges and len(chain) <= len(self._edges):
            f = self._edges[f].parent
            chain.append(f)
        return chain

    def is_under(self, frame: str, ancestor: str) -> bool:
        return ancestor.lstrip("/") in self.ancestors(frame)

    def connected(self, a: str, b: str) -> bool:
        return self.ancestors(a)[-1] == self.ancestors(b)[-1]

    def dynamic_edges(self, target: str, source: str) -> list[str]:
        """The child frames of the time-varying edges between ``target`` and ``source``."""
        up, down = self._split(target, source)
        return [c for c in up + down if not self._edges[c].static]

    def span_ns(self, target: str, source: str) -> tuple[int, int] | None:
        """The times over which every dynamic edge between the frames is known, or None (all static)."""
        spans = [self._edges[c].frozen()[0] for c in self.dynamic_edges(target, source)]
        if not spans:
            return None
        return max(int(t[0]) for t in spans), min(int(t[-1]) for t in spans)

    def stamps(self, target: str, source: str) -> np.ndarray:
        """The stamps of the densest dynamic edge between the frames (empty when all are static)."""
        dyn = [self._edges[c].frozen()[0] for c in self.dynamic_edges(target, source)]
        return max(dyn, key=len) if dyn else np.zeros(0, dtype=np.int64)

    def _split(self, target: str, source: str) -> tuple[list[str], list[str]]:
        target, source = target.lstrip("/"), source.lstrip("/")
        for f in (target, source):
            if not self.has_frame(f):
                raise RecordingError(f"frame '{f}' is not in the bag's TF tree (frames found: "
                                     f"{', '.join(self.frames()) or 'none'}).")
        a, b = self.ancestors(source), self.ancestors(target)
        common = next((f for f in a if f in b), None)
        if common is None:
            raise RecordingError(f"frames '{target}' and '{source}' are in separate TF trees (roots "
                                 f"'{b[-1]}' and '{a[-1]}'); no transform joins them.")
        return a[:a.index(common)], b[:b.index(common)]

    # --- lookups ---------------------------------------------------------------------------------
    def lookup(self, target: str, source: str, times_ns) -> np.ndarray:
        """``T_target_source`` at each time, ``(N, 4, 4)``; NaN where an edge is not known
        (before its first or after its last stamp, beyond MAX_EXTRAPOLATION_NS)."""
        times = np.atleast_1d(np.asarray(times_ns, dtype=np.int64))
        up, down = self._split(target, source)
        T = np.broadcast_to(np.eye(4), (len(times), 4, 4)).copy()
        for child in up:  # source up to the common ancestor: T_common_source = ... T_parent_child
            T = self._edge_at(child, times) @ T
        for child in down:  # then down to target: T_target_common = inv(T_common_target)
            T = _inverse(self._edge_at(child, times)) @ T
        return T

    def _edge_at(self, child: str, times: np.ndarray) -> np.ndarray:
        t, p, q = self._edges[child].frozen()
        if self._edges[child].static or len(t) == 1:
            out = np.broadcast_to(_matrix(p[:1], q[:1]), (len(times), 4, 4)).copy()
            if not self._edges[child].static:
                out[np.abs(times - t[0]) > MAX_EXTRAPOLATION_NS] = np.nan
            return out
        i = np.clip(np.searchsorted(t, times, side="right") - 1, 0, len(t) - 2)
        span = (t[i + 1] - t[i]).astype(float)
        u = np.clip((times - t[i]) / np.where(span > 0, span, 1.0), 0.0, 1.0)
        trans = p[i] + (p[i + 1] - p[i]) * u[:, None]
        out = _matrix(trans, _slerp(q[i], q[i + 1], u))
        out[(times < t[0] - MAX_EXTRAPOLATION_NS) | (times > t[-1] + MAX_EXTRAPOLATION_NS)] = np.nan
        return out


def _slerp(q0: np.ndarray, q1: np.ndarray, u: np.ndarray) -> np.ndarray:
    dot = np.clip(np.sum(q0 * q1, axis=1), -1.0, 1.0)
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    theta = np.arccos(np.abs(dot))
    s = np.sin(theta)
    small = s < 1e-9
    w0 = np.where(small, 1.0 - u, np.sin((1.0 - u) * theta) / np.where(small, 1.0, s))
    w1 = np.where(small, u, np.sin(u * theta) / np.where(small, 1.0, s))
    q = q0 * w0[:, None] + q1 * w1[:, None]
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _matrix(trans: np.ndarray, quat: np.ndarray) -> np.ndarray:
    x, y, z, w = (quat / np.linalg.norm(quat, axis=1, keepdims=True)).T
    T = np.zeros((len(quat), 4, 4))
    T[:, 0, 0], T[:, 0, 1], T[:, 0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)
    T[:, 1, 0], T[:, 1, 1], T[:, 1, 2] = 2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)
    T[:, 2, 0], T[:, 2, 1], T[:, 2, 2] = 2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)
    T[:, :3, 3] = trans
    T[:, 3, 3] = 1.0
    return T


def _inverse(T: np.ndarray) -> np.ndarray:
    R = np.swapaxes(T[:, :3, :3], 1, 2)
    out = np.zeros_like(T)
    out[:, :3, :3] = R
    out[:, :3, 3] = -np.einsum("nij,nj->ni", R, T[:, :3, 3])
    out[:, 3, 3] = 1.0
    return out


def pose_matrix(translation, rotation_xyzw) -> np.ndarray:
    """One ``T`` from a ROS translation and quaternion (the ground floor's conversion)."""
    return tf.make_T(tf.matrix_from_quat(np.asarray(rotation_xyzw, dtype=float)), np.asarray(translation, float))
