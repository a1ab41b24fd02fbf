"""Errors in variables: the terms of the bundle adjustment (calibrate/bundle/problem.py) that
treat each sample's T_base_tcp as an observation with its own noise.

The true arm pose of a sample (``State.tcp``) is an unknown; its prior rows ``[t - t_A,
log(R R_A^T)]`` against the reported pose ``A`` weigh ``(sigma_px / sigma_robot)^2`` beside the
pixel rows (weight 1). The noise levels are estimated by variance components: each group's
weighted square sum over its redundancy (Helmert / Foerstner), the redundancies from the
eliminated tcp blocks of ``H^-1``. A level the data do not support (:func:`drop_unsupported`) is
set to its floor, the arm's pose then exact in that component. A sample whose correction is many robot sigmas off is an
outlier (its images contradict its reported pose).
"""

from __future__ import annotations

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.bundle.noise import NoiseLevels, bartlett_p, pool_axes


def _cross_rows(J: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``J (M, 2, 3)`` row-wise cross ``v (M, 3)``: rows of ``J @ hat(v)``."""
    return np.cross(J, v[:, None, :])



def _chain(A: np.ndarray, kind: int):
    """``(M, t)``: a point in the board's parent frame -> the camera's parent frame, for an arm pose
    ``A`` = T_base_tcp (kind 1: wrist camera, base -> tcp; 2: board on the tool, tcp -> base; 0:
    fixed camera, static board, identity)."""
    if kind == 2:
        return A[:3, :3], A[:3, 3]
    if kind == 1:
        return A[:3, :3].T, -A[:3, :3].T @ A[:3, 3]
    return np.eye(3), np.zeros(3)




class ArmPoseTerms:
    """The tcp-pose terms of :class:`calibrate.bundle.problem.Problem` (a mixin: it uses the problem's
    layout, ``tcp_samples``, ``A_tcp``, ``view_kind``, ``noise`` ...)."""

    def _tcp_jacobian(self, st, Jr, JG, w) -> np.ndarray:
        """(M, 2, 6) d pixel / d [dt, dphi] of the observation's tcp pose (zero: none)."""
        J = np.zeros((self.M, 2, 6))
        tb = np.array([st.boards[k][:3, 3] for k in self.board_keys])[self.bi]
        kind = self.view_kind[self.vi]
        t_A = np.array([st.tcp[int(s_)][:3, 3] if k else np.zeros(3) for s_, k in
                        zip(self.view_sample, self.view_kind)])[self.vi]
        R_A = np.array([st.tcp[int(s_)][:3, :3] if k else np.eye(3) for s_, k in
                        zip(self.view_sample, self.view_kind)])[self.vi]
        m = kind == 1  # wrist: p_tcp = R^T (p_base - t)
        J[m, :, :3] = -JG[m]
        J[m, :, 3:] = _cross_rows(JG[m], (w + tb - t_A)[m])
        m = kind == 2  # board on the tool: p_base = R p_tcp + t
        J[m, :, :3] = Jr[m]
        J[m, :, 3:] = -_cross_rows(Jr[m], np.einsum("mij,mj->mi", R_A[m], (w + tb)[m]))
        return J

    def prior_residuals(self, st) -> np.ndarray:
        """(S, 6) ``[R_A^T (t - t_A), R_A^T log(R R_A^T)]``: every tcp pose against the reported one,
        in the reported tool frame (the robot's noise is modelled per tool axis)."""
        if not self.tcp_samples:
            return np.zeros((0, 6))
        T = np.array([st.tcp[s_] for s_ in self.tcp_samples])
        RT = np.swapaxes(self._A_stack[:, :3, :3], 1, 2)
        out = np.empty((len(T), 6))
        out[:, :3] = np.einsum("sij,sj->si", RT, T[:, :3, 3] - self._A_stack[:, :3, 3])
        out[:, 3:] = np.einsum("sij,sj->si", RT, tf.log_so3(T[:, :3, :3] @ RT))
        return out

    def add_prior(self, normal, st) -> None:
        """The prior rows of every tcp pose into the normal system's blocks (``J = blockdiag(R_A^T,
        R_A^T)`` over ``[dt, dphi]``, weights :meth:`prior_weights`)."""
        pr, pw = self.prior_residuals(st), self.prior_weights()
        J = np.zeros((len(pr), 6, 6))
        RT = np.swapaxes(self._A_stack[:, :3, :3], 1, 2)
        J[:, :3, :3] = J[:, 3:, 3:] = RT
        JW = J * pw[None, :, None]
        normal.Hww += np.swapaxes(J, 1, 2) @ JW
        normal.gw += np.einsum("ski,sk->si", JW, pr)
        normal._reduced = None

    def prior_jacobian(self, j: int) -> np.ndarray:
        """(6, 6) d prior residual / d [dt, dphi] of tcp block ``j``."""
        RT = self.A_tcp[self.tcp_samples[j]][:3, :3].T
        out = np.zeros((6, 6))
        out[:3, :3] = out[3:, 3:] = RT
        return out

    def tcp_outliers(self, noise, z_min: float) -> list[int]:
        """The samples whose pose correction, in units of the robot noise (a NoiseLevels), exceeds
        ``z_min`` and 3x the median."""
        if not self.tcp_samples:
            return []
        pr = self.prior_residuals(self.state)
        z = np.sqrt(np.sum((pr / noise.robot) ** 2, axis=1))
        thr = max(z_min, 3.0 * float(np.median(z)))
        return [s_ for s_, zi in zip(self.tcp_samples, z) if zi > thr]

    def prior_weights(self) -> np.ndarray:
        """(6,) ``(sigma_px / sigma_k)^2`` per tool axis (translation x y z, rotation x y z)."""
        return (self.noise.pixel_px / self.noise.robot) ** 2

    def variance_components(self):
        """Re-estimated NoiseLevels (the pixels' and the robot's, per tool axis or pooled over the
        axes of each kind as ``noise.pooled`` says: noise.pool_axes; the kinematic scale kept)
        from the residuals of the last :meth:`covariance`: each component's weighted square sum
        over its redundancy ``n_k - tr(H^-1 N_k)`` (Helmert / Foerstner variance components); a
        component with less than one degree of freedom keeps its value (None: nothing to
        estimate)."""
        if not self.tcp_samples or getattr(self, "_vc", None) is None:
            return None
        Cb, ss_px, n_px = self._vc
        pw = self.prior_weights()
        pr = self.prior_residuals(self.state)
        Jp = np.array([self.prior_jacobian(j) for j in range(len(self.tcp_samples))])
        u = pw * np.sum(np.diagonal(Jp @ Cb @ np.swapaxes(Jp, 1, 2), axis1=1, axis2=2), axis=0)  # (6,)
        S = len(self.tcp_samples)
        ss, red = np.sum(pr ** 2, axis=0), S - u
        red_px = n_px - (self.n_params - float(u.sum()))
        share = 1 - u / S  # the pixels' share of each component's information
        self.arm_bartlett_p = (bartlett_p(ss[:3], red[:3]), bartlett_p(ss[3:], red[3:]))  # per tool axis
        ss, red, share = pool_axes(ss, red, share, self.noise.pooled)
        self.vc_share = (1.0, share[:3], share[3:])
        sig = np.where(red >= 1, np.sqrt(ss / np.maximum(red, 1e-12)), self.noise.robot)
        sp = float(np.sqrt(ss_px / red_px)) if red_px >= 1 else self.noise.pixel_px
        return NoiseLevels(sp, sig[:3], sig[3:], self.noise.kinematic_scale, self.noise.pooled)


# a robot level the pixels hold less than this share of the information on, and still falling, is
# tested against zero: Helmert's iteration only creeps towards zero there (its precision grows by one
# pixel-precision per round) and the solve stops it (adjust.py), and a level held up there inflates
# the 1-sigma. (Testing levels the pixels see better, up to half of their information, dropped the
# tool-z translation of a real arm and made its split halves disagree more.)
PINNED_SHARE = 0.2
DROP_Z = 3.0  # the drop is refused when the cost rises by more than this many sigmas of its chi-square


def drop_unsupported(prob, make, floor: tuple[float, float], max_iterations: int):
    """The solved errors-in-variables problem ``prob``, or one solved again (``make(noise)`` builds
    it) with the robot levels the data do not support at their ``floor`` (translation m, rotation
    rad). Tested: the levels pinned by the prior (the pixels' share of their information below
    PINNED_SHARE) whose variance-component estimate is not above them. The drop is a test of "no
    robot error in these components": the cost (pixel units) rises by ``dC``; with ``nu`` the
    pixels' share of those components summed over the samples (the degrees of freedom the
    corrections took), ``2 dC / sigma_px^2`` is about chi-square(nu) when there is none, so a rise
    beyond ``nu + DROP_Z sqrt(2 nu)`` keeps the levels (the data need them)."""
    prob.covariance()
    est = prob.variance_components()
    if est is None:
        return prob
    sp, old = prob.noise.pixel_px, prob.noise.robot
    share = np.r_[prob.vc_share[1], prob.vc_share[2]]
    lo = np.repeat(floor, 3)
    drop = (share < PINNED_SHARE) & (est.robot <= old) & (old > lo)
    if not np.any(drop):
        return prob
    new = np.where(drop, lo, old)
    cand = make(prob.noise.with_robot(new))  # the kinematic prior's scale kept
    cand.solve(max_iterations)
    nu = float(np.sum(share[drop]) * len(prob.tcp_samples))
    chi2 = 2.0 * (cand._final[1] - prob._final[1]) / sp ** 2
    return cand if chi2 <= nu + DROP_Z * np.sqrt(2.0 * nu) else prob
