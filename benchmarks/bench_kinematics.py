"""Kinematics speed (issue 22): forward kinematics of every joint in one NumPy pass and the
inverse through the closed form and its Newton refinement, against the per-joint loop they
replace (kept below as the peer, the project's code before the change).

    .venv/bin/python benchmarks/bench_kinematics.py [--repeats 200]

Prints the median time per call and the ratio peer / now for: the six link transforms of one
configuration, T_base_flange of one and of 1,000 configurations, the analytic inverse of one
pose (UR5), and ArmKinematics.ik through a factory-calibrated table (closed form of its
UR-structure part + Newton refinement), with the largest difference between the two results
(the numbers must stay the same). A report, not a test: it always exits 0.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
from hybrid_handeye import kinematics as kin
from hybrid_handeye import transforms as tf


# ----------------------------------------------------------- the peer: the per-joint loop (before)
def peer_link_transforms(q, params=kin.UR5):
    q = np.asarray(q, dtype=float)
    shape = q.shape[:-1]
    qf = q.reshape(-1, 6)
    a, d, th0 = params.a, params.d, params.theta0
    alpha = np.asarray(params.alpha)
    ca, sa = np.cos(alpha), np.sin(alpha)
    out = np.zeros((qf.shape[0], 6, 4, 4))
    for i in range(6):
        ct, st = np.cos(qf[:, i] + th0[i]), np.sin(qf[:, i] + th0[i])
        Ti = out[:, i]
        Ti[:, 0, 0], Ti[:, 0, 1], Ti[:, 0, 2], Ti[:, 0, 3] = ct, -st * ca[i], st * sa[i], a[i] * ct
        Ti[:, 1, 0], Ti[:, 1, 1], Ti[:, 1, 2], Ti[:, 1, 3] = st, ct * ca[i], -ct * sa[i], a[i] * st
        Ti[:, 2, 1], Ti[:, 2, 2], Ti[:, 2, 3] = sa[i], ca[i], d[i]
        Ti[:, 3, 3] = 1.0
    return out.reshape(shape + (6, 4, 4))


def peer_fk(q, params=kin.UR5, frames=False):
    q = np.asarray(q, dtype=float)
    shape = q.shape[:-1]
    links = peer_link_transforms(q, params).reshape(-1, 6, 4, 4)
    T = np.tile(np.eye(4), (links.shape[0], 1, 1))
    out = [T]
    for i in range(6):
        T = T @ links[:, i]
        out.append(T)
    if frames:
        return T.reshape(shape + (4, 4)), np.stack(out, axis=1).reshape(shape + (7, 4, 4))
    return T.reshape(shape + (4, 4))


def peer_ik_numeric(T_target, q_seed, params, iterations):
    T_target = np.asarray(T_target, dtype=float).reshape(-1, 4, 4)
    q = np.broadcast_to(np.asarray(q_seed, dtype=float), (T_target.shape[0], 6)).copy()
    for _ in range(iterations):
        T, F = peer_fk(q, params, frames=True)
        dp = T_target[:, :3, 3] - T[:, :3, 3]
        dphi = tf.log_so3(T_target[:, :3, :3] @ np.swapaxes(T[:, :3, :3], 1, 2))
        e = np.concatenate([dp, dphi], axis=1)
        if np.all(np.linalg.norm(dp, axis=1) + np.linalg.norm(dphi, axis=1) < 1e-10):
            break
        z, p = F[:, :6, :3, 2], F[:, :6, :3, 3]
        J = np.concatenate([np.cross(z, T[:, None, :3, 3] - p), z], axis=2).transpose(0, 2, 1)
        dq = np.einsum("nji,nj->ni", J, np.linalg.solve(J @ J.transpose(0, 2, 1) + 1e-6 * np.eye(6),
                                                        e[..., None])[..., 0])
        step = np.linalg.norm(dq, axis=1, keepdims=True)
        q = q + dq * np.minimum(1.0, 0.5 / np.maximum(step, 1e-12))
    return (q + np.pi) % (2 * np.pi) - np.pi


def peer_ik_analytic(T06, params):
    zero = kin.DHParameters(params.a, params.d, params.alpha)

    def link(i, angle):
        q = np.zeros(6)
        q[i] = angle
        return peer_link_transforms(q, zero)[i]

    d4, d6, a2, a3 = params.d[3], params.d[5], params.a[1], params.a[2]
    th0 = np.asarray(params.theta0)
    p06 = T06[:3, 3]
    p05 = p06 - d6 * T06[:3, 2]
    r = np.hypot(p05[0], p05[1])
    if r < abs(d4):
        return np.zeros((0, 6))
    phi, psi = np.arctan2(p05[1], p05[0]), np.arccos(np.clip(d4 / r, -1, 1))
    out, T60 = [], tf.inv_T(T06)
    for s1 in (1.0, -1.0):
        q1 = phi + s1 * psi + np.pi / 2
        c1, sn1 = np.cos(q1), np.sin(q1)
        c5 = (p06[0] * sn1 - p06[1] * c1 - d4) / d6
        if abs(c5) > 1 + 1e-9:
            continue
        for s5 in (1.0, -1.0):
            q5 = s5 * np.arccos(np.clip(c5, -1, 1))
            sn5 = np.sin(q5)
            X, Y = T60[:3, 0], T60[:3, 1]
            q6 = np.arctan2((-X[1] * sn1 + Y[1] * c1) / sn5, (X[0] * sn1 - Y[0] * c1) / sn5)
            T14 = tf.inv_T(link(0, q1)) @ T06 @ tf.inv_T(link(4, q5) @ link(5, q6))
            px, py = T14[0, 3], T14[1, 3]
            c3 = (px * px + py * py - a2 * a2 - a3 * a3) / (2 * a2 * a3)
            if abs(c3) > 1 + 1e-9:
                continue
            for s3 in (1.0, -1.0):
                q3 = s3 * np.arccos(np.clip(c3, -1, 1))
                q2 = np.arctan2(py, px) - np.arctan2(a3 * np.sin(q3), a2 + a3 * np.cos(q3))
                T34 = tf.inv_T(link(1, q2) @ link(2, q3)) @ T14
                q4 = np.arctan2(T34[1, 0], T34[0, 0])
                out.append((np.array([q1, q2, q3, q4, q5, q6]) - th0 + np.pi) % (2 * np.pi) - np.pi)
    return np.array(out).reshape(-1, 6)


def peer_ik_refined(T06, params):
    seeds = peer_ik_analytic(T06, kin.ur_structure_part(params))
    return peer_ik_numeric(np.repeat(T06[None], len(seeds), 0), seeds, params, 20)


def peer_ik(T06, params, near, limits=kin.UR5_JOINT_LIMITS):
    """ArmKinematics.ik before: every solution's nearest +-2 pi equivalent joint by joint."""
    best, best_cost = None, np.inf
    for sol in peer_ik_refined(T06, params):
        q = np.empty(6)
        for j in range(6):
            lo, hi = limits[j]
            c = sol[j] + 2 * np.pi * np.arange(-2, 3)
            c = c[(c >= lo - 1e-9) & (c <= hi + 1e-9)]
            if c.size == 0:
                q = None
                break
            q[j] = c[np.argmin(np.abs(c - near[j]))]
        if q is None:
            continue
        cost = float(np.max(np.abs(q - near))) + 1e-3 * float(np.sum(np.abs(q - near)))
        if cost < best_cost:
            best, best_cost = q, cost
    return best


# ----------------------------------------------------------- measurement
def median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=200)
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    q1 = rng.uniform(-2.5, 2.5, 6)
    qn = rng.uniform(-2.5, 2.5, (1000, 6))
    calibrated = kin.UR_FACTORY_CALIBRATION.perturb(kin.UR5, 3)
    arm = kin.ArmKinematics(params=calibrated)
    T_ur5 = kin.fk(q1)
    T_cal = kin.fk(q1, calibrated)
    cases = [
        ("link transforms, 1 configuration", lambda: peer_link_transforms(q1), lambda: kin.link_transforms(q1),
         lambda: np.abs(peer_link_transforms(q1) - kin.link_transforms(q1)).max()),
        ("fk, 1 configuration", lambda: peer_fk(q1), lambda: kin.fk(q1),
         lambda: np.abs(peer_fk(q1) - kin.fk(q1)).max()),
        ("fk, 1,000 configurations", lambda: peer_fk(qn), lambda: kin.fk(qn),
         lambda: np.abs(peer_fk(qn) - kin.fk(qn)).max()),
        ("analytic inverse, UR5 (8 solutions)", lambda: peer_ik_analytic(T_ur5, kin.UR5),
         lambda: kin.ik_analytic(T_ur5),
         lambda: np.abs(np.sort(peer_ik_analytic(T_ur5, kin.UR5), 0) - np.sort(kin.ik_analytic(T_ur5), 0)).max()),
        ("inverse through a calibrated table", lambda: peer_ik_refined(T_cal, calibrated),
         lambda: arm.ik_all(T_cal),
         lambda: np.abs(np.sort(peer_ik_refined(T_cal, calibrated), 0) - np.sort(arm.ik_all(T_cal), 0)).max()),
        ("ArmKinematics.ik, calibrated table", lambda: peer_ik(T_cal, calibrated, q1 + 0.1),
         lambda: arm.ik(T_cal, near=q1 + 0.1),
         lambda: np.abs(peer_ik(T_cal, calibrated, q1 + 0.1) - arm.ik(T_cal, near=q1 + 0.1)).max()),
    ]
    print(f"{'case':40s} {'peer ms':>9s} {'now ms':>9s} {'peer/now':>9s} {'max diff':>10s}")
    for name, peer, now, diff in cases:
        tp, tn = median_time(peer, args.repeats), median_time(now, args.repeats)
        print(f"{name:40s} {tp * 1e3:9.3f} {tn * 1e3:9.3f} {tp / tn:9.1f} {diff():10.1e}")


if __name__ == "__main__":
    main()
