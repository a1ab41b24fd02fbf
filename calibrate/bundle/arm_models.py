"""Which nominal DH table a recording's arm has: the one place the solve decides it.

The rig file may state the arm (``robot.model``, e.g. ``UR5e``): that table is the only one
tried. Otherwise the recorded robot model and controller version name the candidates
(:func:`ur_arms.candidates`: a controller answers the family, ``UR5``, and its version tells a
CB3 from an e-Series), and the first whose table makes the recorded joints reproduce the
reported poses (:func:`consistency`, within ``CONSISTENT_MM`` / ``CONSISTENT_DEG``) is taken,
unless a later one reproduces them ``CLEARLY_BETTER``;
the note says which and why, and why an earlier candidate was passed over.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from hybrid_handeye import kinematics, ur_arms
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.errors import CalibrationInputError

# the joints must reproduce the reported poses up to a constant base transform within these, else
# not this table. A UR controller reports through its own factory calibration, not the nominal
# table: three published real calibrations (a UR10, two UR10e) miss their nominal table by up to
# 3.6 mm / 0.42 deg over +-0.3 rad of every joint, 7.1 mm / 0.82 deg over +-0.8 and 9.7 mm /
# 1.31 deg over +-1.5 (tests/test_factory_calibration.py). The simulator's draws sized by them
# (kinematics.UR_FACTORY_CALIBRATION) miss by more on a UR10 (p95 16 mm / 1.1 deg over +-0.8):
# 15 mm / 2 deg refused 8 % of those UR10 arms over +-0.8 and 26 % over +-1.5, these bounds none
# and 2.5 % (400 draws each, 2026-12-22). A refused table turns the kinematic model off, so the
# bounds err on the side of taking the table. A sibling table (UR5 for a UR5e) misses by 38-48 mm
# over +-0.8 to +-1.5 rad (the UR3's: 25-36 mm), only in translation, and 17-20 mm over +-0.3 to
# +-0.5, within the bounds: so of two tables within them the one the controller's version names
# first (ur_arms.candidates) is taken unless the other reproduces the poses CLEARLY_BETTER, as
# the right table does (a factory calibration misses by 2-4 mm where a sibling misses by 17).
CONSISTENT_MM = 25.0
CONSISTENT_DEG = 3.0
CLEARLY_BETTER = 2.0  # a later candidate missing by less than 1/2 of the first's miss is taken instead


@dataclass(frozen=True)
class ArmChoice:
    """The chosen table (``name``, ``params``; both None when none fits) and the note saying why."""

    name: str | None
    params: kinematics.DHParameters | None
    note: str


def consistency(params: kinematics.DHParameters, Q: np.ndarray, A: np.ndarray, T_flange_tcp: np.ndarray):
    """``(worst mm, worst deg)``: how far the joints ``Q`` (N, 6) through ``params`` and the tcp
    offset miss the reported poses ``A`` (N, 4, 4), up to one constant base transform."""
    F = kinematics.fk(Q, params) @ T_flange_tcp
    G = A @ np.array([tf.inv_T(f) for f in F])  # the base transform per sample: constant if consistent
    dt = G[:, :3, 3] - np.median(G[:, :3, 3], axis=0)
    dr = tf.log_so3(G[:, :3, :3] @ G[0, :3, :3].T)
    dr = dr - np.median(dr, axis=0)
    return float(np.max(np.linalg.norm(dt, axis=1)) * 1e3), float(np.degrees(np.max(np.linalg.norm(dr, axis=1))))


def _fits(mm: float, deg: float) -> bool:
    """Whether a table's miss (:func:`consistency`) is within ``CONSISTENT_MM`` / ``CONSISTENT_DEG``."""
    return mm <= CONSISTENT_MM and deg <= CONSISTENT_DEG


def stated_model(robot: dict) -> str | None:
    """The rig file's ``robot.model`` (registry name), None when not stated; a name without a
    table is a :class:`CalibrationInputError` naming the known ones."""
    rig = robot.get("rig") or {}
    if rig.get("model") is None:
        return None
    try:
        return ur_arms.known_arm(rig["model"])
    except ValueError as exc:
        raise CalibrationInputError(f"rig file: robot.model: {exc}.") from None


def choose_arm(robot: dict, Q: np.ndarray, A: np.ndarray, T_flange_tcp: np.ndarray) -> ArmChoice:
    """The DH table of the recorded ``robot`` (its metadata: ``model``, ``controller_version``,
    ``polyscope``, ``rig``) whose joints ``Q`` reproduce the reported poses ``A``."""
    stated = stated_model(robot)
    version = robot.get("controller_version") or robot.get("polyscope")
    if stated is not None:
        names, basis = [stated], "the rig file's robot.model"
    else:
        names, basis = ur_arms.candidates(robot.get("model"), version)
    if not names:
        return ArmChoice(None, None, basis)
    fit = {n: consistency(ur_arms.ARMS[n], Q, A, T_flange_tcp) for n in names}
    fitting = [n for n in names if _fits(*fit[n])]
    misses = [(n, *fit[n]) for n in names if n not in fitting]
    if fitting:
        # the candidates' order (the version's series first) unless another table reproduces the
        # poses clearly better: siblings both within the bounds (small motions) differ little in
        # what the model does with them, so only a clear margin overrules the order
        name = min(fitting, key=lambda n: fit[n][0])
        if fit[fitting[0]][0] <= CLEARLY_BETTER * fit[name][0]:
            name = fitting[0]
        passed = [(n, *fit[n]) for n in names[:names.index(name)]]
        note = f"the {name} DH table ({basis})"
        if passed:
            n0, mm0, deg0 = passed[0]
            note += (f"; the {n0} table, tried first, misses the reported poses by up to {mm0:.1f} mm / "
                     f"{deg0:.2f} deg, the {name}'s reproduces them within {fit[name][0]:.1f} mm / "
                     f"{fit[name][1]:.2f} deg")
        return ArmChoice(name, ur_arms.ARMS[name], note)
    worst = ", ".join(f"the {n} table by up to {mm:.1f} mm / {deg:.2f} deg" for n, mm, deg in misses)
    hint = ""
    if stated is not None:  # the stated arm wins; say whether its family's other member would fit
        other = [n for n in ur_arms.ARMS if ur_arms.family(n) == ur_arms.family(stated) and n != stated]
        fits = [n for n in other if _fits(*consistency(ur_arms.ARMS[n], Q, A, T_flange_tcp))]
        hint = f"; the {fits[0]} table reproduces them: correct robot.model in the rig file" if fits else ""
    return ArmChoice(None, None, f"the recorded joints miss the reported poses ({basis}): {worst} (a different arm, "
                                 f"or another tcp offset){hint}")
