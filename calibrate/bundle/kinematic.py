"""The robot's kinematic error in the image-level solve: small corrections of the arm's DH
parameters, with a prior of the robot's stated kinematic accuracy.

A real arm reports ``A_i = FK(q_i; DH) T_flange_tcp`` from its nominal parameters while it
really stands at ``FK(q_i; DH + delta) T_flange_tcp``. The error is pose-dependent and the
same in every session: the errors-in-variables terms (calibrate/bundle/robot.py, a free 6-dof
correction per sample) treat it as independent per sample, so neither the model's 1-sigma nor
the jackknife sees the bias it leaves in X and Y. Here ``delta`` (per joint ``a``, ``d``,
``alpha``, ``theta0``: 24 numbers, metres and radians) enters the tcp poses' prior rows: a
sample's prior residual (its true pose against the reported one, in the tool frame) is expected
to be ``L_i delta`` (``L_i``: the tool-frame sensitivity of FK at ``q_i``, by central
differences), and ``delta`` has the zero-mean Gaussian prior :class:`KinematicAccuracy`.

A UR controller computes ``A_i`` through its own factory-calibrated table ``DH_c``, millimetres
off the nominal ``DH`` over a workspace; the solve does not know ``DH_c``. The error is modelled
against the reported pose, so the calibration is no part of ``delta`` (the arm's residual
against ``DH_c``); only ``L_i`` is evaluated through ``DH`` rather than ``DH_c``, a relative
change of the order of the calibration's twists (thousandths). Measured on simulated arms
reporting through a drawn calibration (benchmarks/README.md, 2026-12-22): the solve's errors
are the same within 0.01 mm, and its 1-sigma / error within 0.05, as with ``L_i`` through
``DH_c`` or with the controller on the nominal table.

Modes (``BundleOptions.kinematics``):

- ``consider``: ``delta`` stays 0; its prior enters the covariance as a consider parameter
  (Schmidt): with ``B = H^-1 H_{.delta}`` (the sensitivity of the solution to ``delta``),
  ``cov = s^2 H^-1 + B P B^T``.
- ``estimate``: ``delta`` is estimated jointly (bordered Levenberg-Marquardt steps: the
  block-arrow system of calibrate/lsq.py with ``delta`` as a border), prior-regularised; the
  covariance is the same formula with ``P`` replaced by ``delta``'s posterior covariance
  (exactly the marginal covariance of the joint problem). The prior's scale (this arm's error
  over the stated accuracy) is estimated with it, a variance component beside the noise levels
  (calibrate/bundle/kinematic_scale.py).
- ``auto``: ``consider`` first; then ``estimate`` when the data support it
  (:func:`supports_estimation`: the correction would shrink the kinematic share of some
  camera's translation sigma by at least :data:`GAIN`).
- ``off``: today's solve (also when the recording has no joints, the robot's model has no DH
  table here, or the joints do not reproduce the reported poses: the reason is in the result).

Gauge: parameters the data cannot tell from X, Y or the board poses (the last link's ``a6``,
``d6``, ``alpha6``, ``theta6`` against X or the board on the tool; ``d1``, ``theta1`` against the
base side; the sum of ``d2 + d3 + d4`` along the parallel shoulder/elbow/wrist axes) are not
fixed: the prior holds them (their posterior is their prior, their correction zero).

Which truth the sigma is about: the PHYSICAL transforms (the true flange to the camera, the
true base to the fixed camera), as the simulation's truth is. A constant error (the gauge
parameters above) is absorbed by the estimate, so its prior is part of the sigma. The X a user
needs with nominal kinematics is the one that predicts the camera best through them, and
against that X the gauge part is not an error: the 1-sigma is conservative for it. With the
correction estimated, the cameras are the physical ones, to be used with the corrected
kinematics; ``auto`` also keeps the solve through the nominal kinematics before the correction
(``uncorrected`` in the result), the transforms that predict the cameras best with the poses
the controller reports.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from hybrid_handeye import kinematics
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.bundle.arm_models import choose_arm
from hybrid_handeye.calibrate.bundle.kinematic_scale import scale_basis, scale_summary
from hybrid_handeye.calibrate.bundle.pose_field import PoseField
from hybrid_handeye.calibrate.bundle.robot import ArmPoseTerms
from hybrid_handeye.calibrate.errors import CalibrationInputError
from hybrid_handeye.calibrate.result import sigma_of_covariance
from hybrid_handeye.settings import SettingsError, parse_section, setting

KINEMATICS_MODES = ("auto", "estimate", "consider", "off")
PARAM_KINDS = ("a", "d", "alpha", "theta0")
NAMES = tuple(f"{k}{i + 1}" for k in PARAM_KINDS for i in range(6))
MIN_SAMPLES = 10  # fewer arm poses: no estimation in auto
GAIN = 0.8  # auto: estimate when some camera's kinematic translation share falls below GAIN x
_H = 1e-7  # central-difference step (m, rad)

_UR5 = kinematics.UR5_TYPICAL_ERROR


@dataclass(frozen=True)
class KinematicAccuracy:
    """The robot's stated kinematic accuracy: the prior 1-sigma of every DH length (``a_i``,
    ``d_i``), twist and joint zero offset (the rig file's ``robot.kinematic_accuracy``; defaults:
    a factory-calibrated UR5's typical residual, :data:`kinematics.UR5_TYPICAL_ERROR`). A zero
    holds that kind of parameter exactly."""

    link_mm: float = setting(round(_UR5.link_m * 1e3, 9), lo=0, hi=50)
    twist_deg: float = setting(round(math.degrees(_UR5.twist_rad), 9), lo=0, hi=5)
    joint_zero_deg: float = setting(round(math.degrees(_UR5.joint_zero_rad), 9), lo=0, hi=5)

    @classmethod
    def parse(cls, section, where: str = "rig file") -> KinematicAccuracy:
        if isinstance(section, cls):
            return section
        try:
            return parse_section(cls, section, where, error=CalibrationInputError, prefix="robot.kinematic_accuracy.")
        except SettingsError as e:
            raise CalibrationInputError(str(e)) from e

    def sigmas(self) -> np.ndarray:
        """(24,) prior sigmas in :data:`NAMES` order (metres, radians)."""
        link, tw, jz = self.link_mm * 1e-3, math.radians(self.twist_deg), math.radians(self.joint_zero_deg)
        return np.repeat([link, link, tw, jz], 6).astype(float)


@dataclass
class ArmModel:
    """What the kinematic terms need: the nominal parameters, the tcp offset, each sample's
    joints and the estimated parameters (``index`` into :data:`NAMES`, prior ``sigma``);
    ``model`` names the table, ``note`` says why it is this one (calibrate/bundle/arm_models.py)."""

    model: str
    params: kinematics.DHParameters
    T_flange_tcp: np.ndarray
    joints: dict[int, np.ndarray]
    index: np.ndarray
    sigma: np.ndarray
    note: str = ""

    units = "a, d: mm; alpha, theta0: deg"

    def label(self, k: int) -> str:
        return NAMES[k]

    def unit(self, k: int, v: float) -> float:
        return _unit(k, v)

    def sensitivities(self, samples) -> np.ndarray:
        """(S, 6, k) d prior residual / d delta at ``samples``' joints: the tool-frame
        ``[R^T dt, R^T dphi]`` of ``FK(q; DH + delta) T_flange_tcp`` against the nominal pose."""
        Q = np.array([self.joints[s] for s in samples]).reshape(-1, 6)
        T0 = kinematics.fk(Q, self.params) @ self.T_flange_tcp
        RT = np.swapaxes(T0[:, :3, :3], 1, 2)
        vec = np.array([self.params.a, self.params.d, self.params.alpha, self.params.theta0])
        out = np.zeros((len(Q), 6, len(self.index)))
        for c, k in enumerate(self.index):
            pm = []
            for sign in (1.0, -1.0):
                v = vec.copy()
                v.flat[k] += sign * _H
                T = kinematics.fk(Q, kinematics.DHParameters(*v)) @ self.T_flange_tcp
                pm.append(np.concatenate([np.einsum("sij,sj->si", RT, T[:, :3, 3] - T0[:, :3, 3]),
                                          np.einsum("sij,sj->si", RT, tf.log_so3(T[:, :3, :3] @ RT))], axis=1))
            out[:, :, c] = (pm[0] - pm[1]) / (2 * _H)
        return out


def arm_model(dataset, accuracy: KinematicAccuracy | None = None) -> tuple[ArmModel | None, str]:
    """``(model, note)``: the kinematic model of ``dataset``'s robot, or None and why not."""
    joints = getattr(dataset, "joints", None) or {}
    robot = getattr(dataset, "robot", None) or {}
    if not joints or any(s not in joints for s in dataset.samples):
        return None, "the input has no joint angles (a pose table or capture folder): the robot's kinematic " \
                     "error is not modelled"
    T_ft = tf.T_from_pose6(np.asarray(robot.get("tcp_offset") or np.zeros(6), dtype=float))
    samples = sorted(dataset.samples)
    choice = choose_arm(robot, np.array([joints[s] for s in samples]),
                        np.array([dataset.samples[s][1] for s in samples]), T_ft)
    if choice.params is None:
        return None, f"{choice.note}: the robot's kinematic error is not modelled"
    if accuracy is None:
        accuracy = KinematicAccuracy.parse((robot.get("rig") or {}).get("kinematic_accuracy"))
    sig = accuracy.sigmas()
    index = np.flatnonzero(sig > 0)
    if not len(index):
        return None, "robot.kinematic_accuracy is zero: the kinematics are taken as exact"
    return ArmModel(choice.name, choice.params, T_ft, {s: np.asarray(q, dtype=float) for s, q in joints.items()},
                    index, sig[index], choice.note), choice.note


class KinematicTerms(ArmPoseTerms):
    """The kinematic correction in :class:`calibrate.bundle.problem.Problem` (a mixin on top of
    the arm-pose terms). ``State.kin`` holds ``delta`` when it is estimated (None: not)."""

    def _kin_init(self, dataset, state) -> None:
        """``noise.kinematic_scale``: the scale ``k`` of the prior (kinematic_scale.py); ``kin.sigma``
        is ``k`` x the stated accuracy."""
        self.kin = None
        self.kin_scale = self.noise.kinematic_scale if self.noise is not None else 1.0
        if self.eiv and self.tcp_samples and self.opts.pose_field:
            self.kin = PoseField.of(dataset)
        elif self.eiv and self.tcp_samples and self.opts.kinematics != "off":
            self.kin = arm_model(dataset, self.opts.kinematic_accuracy)[0]
            if self.kin is not None:
                self.kin = dataclasses.replace(self.kin, sigma=self.kin.sigma * self.kin_scale)
        self.kin_estimate = self.kin is not None and state.kin is not None
        if self.kin is not None:
            self.kin_L = self.kin.sensitivities(self.tcp_samples)
            if state.kin is not None and len(state.kin) != len(self.kin.index):
                raise ValueError("State.kin does not match the kinematic model")

    def prior_residuals(self, st) -> np.ndarray:
        out = super().prior_residuals(st)
        if getattr(self, "kin_estimate", False) and st.kin is not None:
            out = out - np.einsum("skc,c->sk", self.kin_L, st.kin)
        return out

    def kin_prior_weights(self) -> np.ndarray:
        return (self.noise.pixel_px / self.kin.sigma) ** 2

    def kin_cost(self, st) -> float:
        if not self.kin_estimate:
            return 0.0
        return 0.5 * float(np.sum(self.kin_prior_weights() * st.kin ** 2))

    def _border(self, st=None, with_gradient: bool = True):
        """``(Hb (P, k), Hdd (k, k) data part, g_delta)``: the coupling of every unknown of the
        normal system to ``delta`` (only the tcp blocks couple, through their prior rows), the
        data's information on ``delta`` and its gradient (with its prior)."""
        pw = self.prior_weights()
        RT = np.swapaxes(self._A_stack[:, :3, :3], 1, 2)
        Jp = np.zeros((len(RT), 6, 6))
        Jp[:, :3, :3] = Jp[:, 3:, 3:] = RT
        WL = pw[None, :, None] * self.kin_L  # (S, 6, k)
        Hb = np.zeros((self.n_params, self.kin_L.shape[2]))
        blocks = -np.swapaxes(Jp, 1, 2) @ WL  # (S, 6, k)
        for j, s_ in enumerate(self.tcp_samples):
            o = self.tcp_off[s_]
            Hb[o:o + 6] = blocks[j]
        Hdd = np.einsum("ski,skj->ij", self.kin_L, WL)
        g = None
        if with_gradient:
            g = -np.einsum("ski,sk->i", WL, self.prior_residuals(st)) + self.kin_prior_weights() * st.kin
        return Hb, Hdd, g

    def _step(self, normal, lam: float) -> np.ndarray:
        """The damped step over all unknowns (and ``delta`` when it is estimated, appended)."""
        D = normal.damped(lam)
        if not self.kin_estimate:
            return D.step()
        st = self.state_eval
        Hb, Hdd, g = self._border(st)
        Hdd = Hdd + np.diag(self.kin_prior_weights())
        Hdd = Hdd + lam * np.diag(np.diag(Hdd))
        Y = np.column_stack([D.solve(Hb[:, c]) for c in range(Hb.shape[1])])
        z = D.step()
        dd = np.linalg.solve(Hdd - Hb.T @ Y, -g - Hb.T @ z)
        return np.concatenate([z - Y @ dd, dd])

    def kin_uncertainty(self, normal):
        """At the solution (``normal``: the final normal system, pixel rows weigh 1):
        ``(B, info, C_delta)``: the solution's sensitivity to ``delta`` (P, k; d x / d delta), the
        data's information on ``delta`` (k, k, physical units) and ``delta``'s covariance (its
        posterior when estimated, else its prior)."""
        Hb, Hdd, _ = self._border(with_gradient=False)
        Y = np.column_stack([normal.solve(Hb[:, c]) for c in range(Hb.shape[1])])
        info = (Hdd - Hb.T @ Y) / self.noise.pixel_px ** 2
        info = 0.5 * (info + info.T)
        prior = np.diag(self.kin.sigma ** 2)
        C = np.linalg.inv(info + np.diag(1.0 / self.kin.sigma ** 2)) if self.kin_estimate else prior
        return -Y, info, C

    def variance_components(self):
        """As :meth:`ArmPoseTerms.variance_components`, with the tcp blocks' covariance widened by
        the estimated ``delta``'s (the prior residuals depend on it too), and a fourth component:
        the scale of ``delta``'s prior (kinematic_scale.py; estimated with ``delta``, else kept)."""
        if not (self.kin_estimate and getattr(self, "_vc", None) is not None):
            return self._with_scale(super().variance_components(), self.kin_scale)
        Cb, ss, n = self._vc
        normal = self._final[0]
        Hb, Hdd, _ = self._border(with_gradient=False)
        Y = np.column_stack([normal.solve(Hb[:, c]) for c in range(Hb.shape[1])])
        D = Hdd - Hb.T @ Y  # the data's information on delta (pixel units)
        Cd = np.linalg.inv(D + np.diag(self.kin_prior_weights()))
        RT = np.swapaxes(self._A_stack[:, :3, :3], 1, 2)
        Jinv = np.zeros((len(RT), 6, 6))  # the inverse of the prior rows' Jacobian blockdiag(R^T, R^T)
        Jinv[:, :3, :3] = Jinv[:, 3:, 3:] = np.swapaxes(RT, 1, 2)
        Yb = np.array([Y[self.tcp_off[s_]:self.tcp_off[s_] + 6] for s_ in self.tcp_samples])
        M = Yb + Jinv @ self.kin_L  # (S, 6, k)
        self._vc = (Cb + M @ Cd[None] @ np.swapaxes(M, 1, 2), ss, n)
        basis = scale_basis(self.state.kin, self.kin.sigma, D / self.noise.pixel_px ** 2, self.kin_scale)
        try:
            return self._with_scale(super().variance_components(), 1.0 if basis.k is None else basis.k)
        finally:
            self._vc = (Cb, ss, n)

    def _with_scale(self, est, k: float):
        """The robot's variance components (a NoiseLevels) with the prior's scale ``k`` (its share
        of the pixels' information is 1: it never counts as pinned)."""
        if est is None:
            return None
        self.vc_share = (*self.vc_share[:3], 1.0)
        return dataclasses.replace(est, kinematic_scale=float(k))


# ---------------------------------------------------------------------------------------------- after a solve
def _camera_shares(prob, B: np.ndarray, C: np.ndarray) -> dict[str, np.ndarray]:
    """Per camera the 6x6 covariance ``B_c C B_c^T`` the kinematic parameters add."""
    return {n: B[o:o + 6] @ C @ B[o:o + 6].T for n, o in prob.cam_off.items()}


def supports_estimation(prob) -> tuple[bool, str]:
    """``(estimate, why)`` for ``auto``, at a solve with ``delta`` held at 0: estimate when the arm
    made at least :data:`MIN_SAMPLES` poses and the correction's posterior would shrink the
    kinematic share of some camera's translation 1-sigma to :data:`GAIN` x its prior share or
    less (in a linear Gaussian model estimating never hurts in expectation; this asks that it
    helps enough to be worth the risk of a kinematic model that does not fit the arm)."""
    B, info, P = prob.kin_uncertainty(prob._final[0])
    post = np.linalg.inv(info + np.diag(1.0 / prob.kin.sigma ** 2))
    before, after = _camera_shares(prob, B, P), _camera_shares(prob, B, post)
    def mm(c):
        return sigma_of_covariance(c)["translation_mm"]

    ratios = {n: mm(after[n]) / max(mm(before[n]), 1e-12) for n in before}
    best = min(ratios.values()) if ratios else 1.0
    n_dir = int(np.sum(np.linalg.eigvalsh(np.sqrt(P) @ info @ np.sqrt(P)) >= 1.0))
    S = len(prob.tcp_samples)
    text = (f"{n_dir} of {len(prob.kin.index)} kinematic directions are determined better by the data than by the "
            f"prior; estimating would shrink the kinematic share of the translation 1-sigma to "
            + ", ".join(f"{r:.2f}x ({n})" for n, r in ratios.items()) + f" with {S} arm poses")
    ok = S >= MIN_SAMPLES and best <= GAIN
    return ok, text + ("" if ok else f" (estimated when some camera gets {GAIN:g}x or less, with at least "
                                     f"{MIN_SAMPLES} arm poses)")


def kinematic_summary(prob, mode: str, why: str) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict]:
    """``({camera: 6x6 covariance share}, {camera: the part a jackknife sees}, summary for the
    result)`` at the final solve. A jackknife re-solves the same arm: it sees none of the prior's
    share, only the scatter of an estimated correction, ``B C I C B^T`` (``I``: the data's
    information on ``delta``, ``C`` its posterior covariance)."""
    B, info, C = prob.kin_uncertainty(prob._final[0])
    shares = _camera_shares(prob, B, C)
    seen = _camera_shares(prob, B, C @ info @ C) if prob.kin_estimate else {n: 0.0 * c for n, c in shares.items()}
    k_used = prob.kin_scale
    basis = scale_basis(prob.state.kin, prob.kin.sigma, info, k_used) if prob.kin_estimate else None
    scale, scale_warning = scale_summary(basis, k_used, bool(prob.kin_estimate))
    out = {"model": prob.kin.model, "mode": mode, "applied": bool(prob.kin_estimate), "why": why,
           "model_note": prob.kin.note,
           "prior_sigma": {prob.kin.label(k): prob.kin.unit(k, s / k_used) for k, s in zip(prob.kin.index,
                                                                                         prob.kin.sigma)},
           "prior_scale": scale, "sigma_share": {n: sigma_of_covariance(c) for n, c in shares.items()}}
    if scale_warning and not isinstance(prob.kin, PoseField):  # the field's prior is no setting of the arm's
        out["warning"] = scale_warning
    if prob.kin_estimate:
        d, sd = prob.state.kin, np.sqrt(np.diag(C))
        out["correction"] = {prob.kin.label(k): {"value": prob.kin.unit(k, v), "sigma": prob.kin.unit(k, s)}
                             for k, v, s in zip(prob.kin.index, d, sd)}
        out["units"] = prob.kin.units
        chi2 = float(np.sum((d / prob.kin.sigma) ** 2))
        # the corrections the data determine: the prior group's redundancy k - tr(P^-1 C) (Helmert);
        # with a right prior chi2 is about that many (chi-square), far more: the prior is too tight
        red = float(len(d) - np.sum(np.diag(C) / prob.kin.sigma ** 2))
        out["prior_mahalanobis2"] = chi2
        out["data_determined"] = red
        if chi2 > red + 5 * math.sqrt(2 * max(red, 1.0)):
            out["warning"] = (f"the estimated DH corrections are larger than the prior ({k_used:.2f}x the robot's "
                              f"stated kinematic accuracy) allows (squared prior distance {chi2:.1f} where about "
                              f"{red:.1f} is expected): the arm is less accurate than robot.kinematic_accuracy "
                              "says, or departs from its DH table in ways the corrections do not model "
                              "(elasticity, backlash, a wrong tcp offset); check the accuracy setting, or compare "
                              "with --kinematics consider.")
    return shares, seen, out


def _unit(k: int, v: float) -> float:
    return float(v * 1e3) if k < 12 else float(np.degrees(v))


def initial_mode(dataset, opts) -> tuple[str, ArmModel | None, str]:
    """``(mode, model, why)`` before the solve: ``off`` (and why) when the kinematic error cannot
    be modelled, else the option's mode (``auto`` is decided after the first solve)."""
    if opts.kinematics == "off" and not opts.pose_field:
        return "off", None, "--kinematics off"
    if not opts.robot_error:
        return "off", None, "the arm's poses are taken as exact (--no-robot-error, --arm-model exact)"
    if opts.pose_field:
        field = PoseField.of(dataset)
        return ("estimate", field, "--arm-model smooth") if field is not None else \
            ("off", None, "too few arm poses for a pose field")
    model, why = arm_model(dataset, opts.kinematic_accuracy)
    if model is None:
        return "off", None, why
    return opts.kinematics, model, f"--kinematics {opts.kinematics}" if opts.kinematics != "auto" else ""
