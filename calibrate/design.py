"""The expected 1-sigma of X and Y for a set of arm poses not yet visited (experiment design).

The image-level model at the current estimate: per sample ``i`` of board pose ``j`` the wrist
camera sees the board corners at ``B_i = X^-1 A_i^-1 W_j`` and each fixed camera at
``C_i = Y^-1 W_j``; every corner's pixel carries independent noise ``pixel_sigma_px``. The corners
depend on the unknowns only through the two board poses, so the Fisher information of the
pixels is exactly that of the board poses with the information of a PnP on the projected
corners (:func:`pose_information`), carried through the pose Jacobian of :mod:`calibrate.crb`.
Distortion is left out of the projection (it moves the corners by a few pixels, not the
information).

The arm as the solve has it:

- its reading noise (``ArmNoise``: per reported pose, tool-frame translation and rotation, per
  axis), added to the wrist board pose's covariance through ``B = X^-1 A^-1 W``;
- its kinematic error (the stated accuracy of the DH table, :class:`calibrate.bundle.kinematic.
  ArmModel`): one error ``delta`` for the whole session, correlated across samples, so a
  consider parameter (as :mod:`calibrate.solvers.arm_share`): ``cov += S P S^T`` with ``S`` the
  unknowns' first-order response to ``delta`` through every sample's tool-frame sensitivity
  ``L_i`` at its joints. With ``kin_estimate`` it is estimated with X and Y instead, as the offline
  solve does with ``kinematics`` auto or estimate: its prior and the pixels' information on it
  (``D``) enter the system and the data narrow it (``cov = (F - H (D + P^-1)^-1 H^T)^-1``).

The unknowns are X, Y and every group's board pose (nothing is eliminated before the consider
term is formed): a design of G groups is a (12 + 6G)-square system, inverted once per design.
:class:`Design` accumulates samples; :meth:`Design.sigma_with` scores one more sample (its :meth:`Design.terms`,
computed once per candidate) without changing the design: one inversion per candidate.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.crb import _tangent_jacobian

N_XY = 12
# A weak prior on X and Y (1-sigma per axis) so that what one board pose already pins down (X)
# can be scored before Y is determined (Y and the first board pose are confounded until a
# second board pose): far above any 1-sigma a calibration reports, it changes none of them.
PRIOR_M = 1.0
PRIOR_RAD = 1.0


@dataclass(frozen=True)
class CameraModel:
    """A camera as the information needs it: pinhole ``K`` (3x3), image ``size`` (w, h)."""

    K: np.ndarray
    size: tuple[int, int]


@dataclass(frozen=True)
class ArmNoise:
    """Per reported pose, 1-sigma per tool-frame axis (m, rad)."""

    translation_m: float = 0.02e-3
    rotation_rad: float = float(np.radians(0.001))


@dataclass(frozen=True)
class Sigma:
    """1-sigma (RMS over the three axes, ``sqrt(trace)``) of X and Y: mm and degrees."""

    t_X_mm: float
    rot_X_deg: float
    t_Y_mm: float
    rot_Y_deg: float

    @property
    def worst_mm(self) -> float:
        return max(self.t_X_mm, self.t_Y_mm)

    @property
    def worst_deg(self) -> float:
        return max(self.rot_X_deg, self.rot_Y_deg)

    def score(self, ref_mm: float, ref_deg: float) -> float:
        """The one number a planner minimises: the worst of the translation 1-sigma over ``ref_mm``
        and the rotation 1-sigma over ``ref_deg`` (targets, or a scale that weighs the two), over
        the quantities the data determine (below a tenth of the weak prior, :data:`PRIOR_M` /
        :data:`PRIOR_RAD`); when none is yet (the first moves of a session), the root sum of
        squares of all four."""
        t = [v / ref_mm for v in (self.t_X_mm, self.t_Y_mm) if v < PRIOR_M * 1e2]
        r = [v / ref_deg for v in (self.rot_X_deg, self.rot_Y_deg) if v < np.degrees(PRIOR_RAD) / 10]
        if not t and not r:
            return float(np.sqrt((self.t_X_mm**2 + self.t_Y_mm**2) / ref_mm**2
                                 + (self.rot_X_deg**2 + self.rot_Y_deg**2) / ref_deg**2))
        return float(max(t + r))


def sigma_of(cov_xy: np.ndarray) -> Sigma:
    def rms(k: int) -> float:
        return float(np.sqrt(max(np.trace(cov_xy[3 * k:3 * k + 3, 3 * k:3 * k + 3]), 0.0)))

    return Sigma(rms(0) * 1e3, float(np.degrees(rms(1))), rms(2) * 1e3, float(np.degrees(rms(3))))


def pose_information(T_cam_board: np.ndarray, points: np.ndarray, cam: CameraModel, pixel_sigma_px: float,
                     margin_px: float = 8.0) -> np.ndarray:
    """(6, 6) information on ``[dphi, dt]`` of the board pose (``R = exp(dphi) R0``, ``t = t0 +
    dt``, the order of :func:`calibrate.crb._tangent_jacobian`'s rows) from the corners ``points``
    (board frame) that project inside the image; zero when none does."""
    P = tf.transform_points(T_cam_board, points)
    z = P[:, 2]
    front = z > 1e-3
    uv = np.full((len(P), 2), -1.0)
    uv[front] = P[front, :2] / z[front, None] @ cam.K[:2, :2].T + cam.K[:2, 2]
    w, h = cam.size
    seen = front & (uv[:, 0] >= margin_px) & (uv[:, 0] <= w - margin_px) & (uv[:, 1] >= margin_px) \
        & (uv[:, 1] <= h - margin_px)
    if not np.any(seen):
        return np.zeros((6, 6))
    P, z = P[seen], z[seen]
    fx, fy = cam.K[0, 0], cam.K[1, 1]
    D = np.zeros((len(P), 2, 3))  # d uv / d p_cam
    D[:, 0, 0] = fx / z
    D[:, 0, 2] = -fx * P[:, 0] / z**2
    D[:, 1, 1] = fy / z
    D[:, 1, 2] = -fy * P[:, 1] / z**2
    Rp = P - T_cam_board[:3, 3]  # R p: the rotated point; dp_cam = -[R p]x dphi + dt
    Jp = np.concatenate([-tf.hat(Rp), np.broadcast_to(np.eye(3), (len(P), 3, 3))], axis=2)
    J = (D @ Jp).reshape(-1, 6)
    return J.T @ J / pixel_sigma_px**2


def arm_jacobian(X: np.ndarray, T_cam_board: np.ndarray) -> np.ndarray:
    """(6, 6): ``[dphi_B, dt_B]`` per tool-frame ``[translation, rotation]`` of the arm's true pose
    away from the reported one (``B = X^-1 A^-1 W`` with ``A -> A exp(u)``: ``B -> exp(-Ad_{X^-1} u) B``)."""
    eta = -tf.adjoint(tf.inv_T(X))  # twist [rho, phi] of the left perturbation of B
    M = np.zeros((6, 6))
    M[0:3] = eta[3:]
    M[3:6] = eta[:3] - tf.hat(T_cam_board[:3, 3]) @ eta[3:]
    return M


@dataclass
class Design:
    """Samples (planned or taken) of a wrist + fixed camera pair at the current estimate.

    ``X`` = T_tcp_wrist, ``Y`` = T_base_fixed, ``points`` the board's corners; ``kin_prior``
    (k,) the kinematic parameters' prior 1-sigma (None: the arm's kinematics taken as exact);
    ``kin_estimate``: those parameters estimated (else considered: module docstring)."""

    X: np.ndarray
    Y: np.ndarray
    points: np.ndarray
    wrist: CameraModel
    fixed: CameraModel
    pixel_sigma_px: float = 0.3
    arm_noise: ArmNoise = field(default_factory=ArmNoise)
    kin_prior: np.ndarray | None = None
    boards: list[np.ndarray] = field(default_factory=list)  # W per group, in order of first use
    F: np.ndarray = field(default_factory=lambda: np.zeros((N_XY, N_XY)))
    H: np.ndarray | None = None  # (12 + 6G, k) the consider cross term
    kin_estimate: bool = False
    D: np.ndarray | None = None  # (k, k) the pixels' information on the kinematic parameters
    n: int = 0

    def group(self, W: np.ndarray) -> int:
        """The index of board pose ``W`` (added when new)."""
        for j, Wj in enumerate(self.boards):
            if np.allclose(Wj, W, atol=1e-9):
                return j
        self.boards.append(np.asarray(W, dtype=float))
        m = self.F.shape[0] + 6
        F = np.zeros((m, m))
        F[:-6, :-6] = self.F
        self.F = F
        if self.H is not None:
            self.H = np.vstack([self.H, np.zeros((6, self.H.shape[1]))])
        return len(self.boards) - 1

    def terms(self, A: np.ndarray, j: int, L: np.ndarray | None = None):
        """One sample's ``(cols, F_i (18x18), H_i (18xk) or None, D_i (kxk) or None)`` over ``[X, Y,
        W_j]`` (``D_i``: its information on the kinematic parameters): ``A`` its
        reported T_base_tcp, ``j`` its group, ``L`` (6, k) the tool-frame sensitivity of its pose
        to the kinematic parameters."""
        W = self.boards[j]
        J = _tangent_jacobian(A[None], np.zeros(1, dtype=int), self.X, self.Y, W[None])[0]  # (12, 18)
        B = tf.inv_T(self.X) @ tf.inv_T(A) @ W
        C = tf.inv_T(self.Y) @ W
        info_B = pose_information(B, self.points, self.wrist, self.pixel_sigma_px)
        info_C = pose_information(C, self.points, self.fixed, self.pixel_sigma_px)
        M = arm_jacobian(self.X, B)
        s = self.arm_noise
        arm_cov = np.diag([s.translation_m**2] * 3 + [s.rotation_rad**2] * 3)
        # the wrist pose's information with the arm's reading noise added to its covariance
        cov_B = np.linalg.pinv(info_B, hermitian=True) if np.any(info_B) else None
        Winv = np.zeros((12, 12))
        if cov_B is not None:
            Winv[:6, :6] = np.linalg.pinv(cov_B + M @ arm_cov @ M.T, hermitian=True)
        Winv[6:, 6:] = info_C
        F_i = J.T @ Winv @ J
        ML = None if L is None else M @ L
        H_i = None if L is None else J.T @ Winv[:, :6] @ ML
        D_i = None if L is None else ML.T @ Winv[:6, :6] @ ML
        cols = np.r_[np.arange(N_XY), N_XY + 6 * j + np.arange(6)]
        return cols, F_i, H_i, D_i

    def add(self, A: np.ndarray, W: np.ndarray, L: np.ndarray | None = None) -> None:
        """Adds a sample (reported pose ``A``, its group's board pose ``W``)."""
        self.add_terms(self.terms(np.asarray(A, dtype=float), self.group(W), L))

    def add_terms(self, terms) -> None:
        """Adds a sample given as its :meth:`terms`."""
        cols, F_i, H_i, D_i = terms
        self.F[np.ix_(cols, cols)] += F_i
        if H_i is not None and self.kin_prior is not None:
            if self.H is None:
                self.H, self.D = np.zeros((self.F.shape[0], H_i.shape[1])), np.zeros((H_i.shape[1],) * 2)
            self.H[cols] += H_i
            self.D += D_i
        self.n += 1

    def sigma(self) -> Sigma | None:
        """The 1-sigma of what has been added; None when X and Y are not yet determined."""
        return _sigma(self.F, self.H, self.kin_prior, self.D if self.kin_estimate else None)

    def sigma_with(self, terms) -> Sigma | None:
        """The 1-sigma with one more sample, given as its :meth:`terms` (the design unchanged)."""
        cols, F_i, H_i, D_i = terms
        F = self.F.copy()
        F[np.ix_(cols, cols)] += F_i
        H, D = self.H, self.D
        if H_i is not None and self.kin_prior is not None:
            H = np.zeros((F.shape[0], H_i.shape[1])) if H is None else H.copy()
            D = D_i if D is None else D + D_i
            H[cols] += H_i
        return _sigma(F, H, self.kin_prior, D if self.kin_estimate else None)


def _sigma(F: np.ndarray, H: np.ndarray | None, prior: np.ndarray | None,
           D: np.ndarray | None = None) -> Sigma | None:
    """The 1-sigma of X and Y from the information ``F``; with the kinematic parameters' cross
    term ``H`` and prior 1-sigma ``prior``, considered, or estimated when their own information
    ``D`` is given."""
    F = F.copy()
    if H is not None and prior is not None and D is not None:  # estimated: their Schur complement
        F = F - H @ np.linalg.solve(D + np.diag(prior ** -2.0), H.T)
        H = None
    F[np.arange(N_XY), np.arange(N_XY)] += np.tile(np.r_[[PRIOR_M**-2] * 3, [PRIOR_RAD**-2] * 3], 2)
    keep = np.diag(F) > 0  # a board pose with no sample yet carries nothing
    F = F[np.ix_(keep, keep)]
    d = np.sqrt(np.diag(F))
    S = F / np.outer(d, d)
    w, V = np.linalg.eigh(S)
    if w[0] <= 1e-12 * w[-1]:
        return None
    Sinv = (V / w) @ V.T / np.outer(d, d)
    cov = Sinv[:N_XY, :N_XY]
    if H is not None and prior is not None:
        G = Sinv[:N_XY] @ H[keep]  # (12, k)
        cov = cov + (G * prior**2) @ G.T
    return sigma_of(cov)
