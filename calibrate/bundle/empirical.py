"""The empirical 1-sigma beside the model's: a delete-one-unit jackknife of the image-level solve.

Units are the board's groups when there are enough of them (a group's views share one board
pose, so errors that repeat within a group count once), else blocks of samples (every K-th
sample). Each jackknife solve starts from the full solution with the noise levels held, so it
costs a few Levenberg-Marquardt iterations. The jackknife variance of a camera pose is
``(K - 1) / K sum_k (theta_k - mean)^2`` over its 6 perturbation coordinates (translation in
the parent frame, rotation left); its 1-sigma is defined like the model's (square root of the
trace of the translation and of the rotation block).

When the two disagree by more than :data:`DISAGREE` the result carries a warning: an empirical
sigma well above the model's means an error the model leaves out (pose-dependent robot
kinematics, wrong intrinsics, a board that moved, correlated corner errors); well below it
usually means the model over-states a noise level (or too few units to tell).

Where the jackknife is significantly larger, the reported covariance is inflated
(:func:`inflation_factors`, :func:`inflate`). The test, per camera and block (translation,
rotation): with the model right, the jackknife covariance ``J`` of K units is about
``Wishart(K - 1, S) / (K - 1)`` (``S``: the model's covariance), so ``tr J / tr S`` is about
``chi2(nu) / nu`` with the Satterthwaite degrees of freedom ``nu = (K - 1) (sum l)^2 / sum l^2``
(``l``: the eigenvalues of ``S``'s block; ``nu`` from K - 1 to 3 (K - 1)). Above its
``1 - ALPHA`` quantile the model misses an error: the block is scaled by ``tr J / tr S``, so its
1-sigma becomes the jackknife's. A model that is right fires at the rate ALPHA per block.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.bundle.problem import Problem
from hybrid_handeye.calibrate.result import inflation_of, inflation_text, sigma_of_covariance

MAX_UNITS = 8  # jackknife units (groups or sample blocks)
MIN_UNITS = 5
MIN_GROUPS = 5  # with at least this many groups the units are groups
DISAGREE = 2.0
ALPHA = 0.05  # false-alarm rate of the inflation test, per camera and block (translation, rotation)
BLOCKS = (("translation", slice(0, 3)), ("rotation", slice(3, 6)))


def jackknife_units(views, active) -> tuple[np.ndarray, str]:
    """``(unit per view (-1: inactive), "groups" | "samples")``."""
    idx = np.nonzero(active)[0]
    unit = np.full(len(views), -1)
    groups = sorted({views[i].group for i in idx})
    if len(groups) >= MIN_GROUPS:
        k = min(MAX_UNITS, len(groups))
        gmap = {g: j % k for j, g in enumerate(groups)}
        for i in idx:
            unit[i] = gmap[views[i].group]
        return unit, "groups"
    samples = sorted({views[i].sample for i in idx})
    k = min(MAX_UNITS, len(samples))
    smap = {s: j % k for j, s in enumerate(samples)}
    for i in idx:
        unit[i] = smap[views[i].sample]
    return unit, "samples"


def _delta(T: np.ndarray, T0: np.ndarray) -> np.ndarray:
    return np.r_[T[:3, 3] - T0[:3, 3], tf.log_so3(T[:3, :3] @ T0[:3, :3].T)]


@dataclass(frozen=True)
class JackknifeFold:
    """One jackknife solve: the samples it left out and its camera poses (T_tcp_cam / T_base_cam),
    solved without them (what calibrate/validation.py predicts the left-out views with)."""

    held_out: frozenset[int]
    cameras: dict[str, np.ndarray]
    boards: dict = field(default_factory=dict)  # its board poses: group -> T_base_board, "tool" -> T_tcp_board


def jackknife(dataset, prob: Problem, active, P_all, keep,
              max_iterations: int = 8) -> tuple[dict, tuple[JackknifeFold, ...]]:
    """``(per camera of prob (solved): {cov (6x6, [dt, dphi]), units, by}, the folds)``; ``({}, ())``
    when there are fewer than MIN_UNITS units or a jackknife solve leaves a camera out."""
    views = dataset.views
    unit, by = jackknife_units(views, active)
    K = int(unit.max()) + 1
    if K < MIN_UNITS:
        return {}, ()
    full = prob.state
    deltas: dict[str, list] = {n: [] for n in prob.cam_names}
    folds = []
    # samples the solve left out as outliers are new to every fold too: spread over the folds, so the
    # cross-validated prediction (calibrate/validation.py) predicts them as well
    used = {int(views[i].sample) for i in np.nonzero(active)[0]}
    unused = sorted({int(v.sample) for v in views} - used)
    for k in range(K):
        act = active & (unit != k)
        st = full.copy_state()
        st.drop_unobserved(views, act)
        try:
            p = Problem(dataset, prob.opts, act, st, P_all, prob.scale, keep, noise=prob.noise)
        except (ValueError, IndexError):
            return {}, ()
        if set(p.cam_names) != set(prob.cam_names):
            return {}, ()
        p.solve(max_iterations)
        for n in prob.cam_names:
            deltas[n].append(_delta(p.state.cams[n], full.cams[n]))
        left_out = frozenset(int(views[i].sample) for i in np.nonzero(active & (unit == k))[0]) | set(unused[k::K])
        folds.append(JackknifeFold(left_out, {n: p.state.cams[n].copy() for n in prob.cam_names},
                                   {k: W.copy() for k, W in p.state.boards.items()}))
    out = {}
    for n, d in deltas.items():
        dev = np.asarray(d) - np.mean(d, axis=0)
        out[n] = {"cov": (K - 1) / K * dev.T @ dev, "units": K, "by": by}
    return out, tuple(folds)


def empirical_sigma(jk: dict) -> dict:
    """Per camera of a :func:`jackknife`: ``{translation_mm, rotation_deg, units, by}``."""
    return {n: {**sigma_of_covariance(j["cov"]), "units": j["units"], "by": j["by"]} for n, j in jk.items()}


def inflation_factors(J: np.ndarray, S: np.ndarray, K: int) -> dict:
    """The test of the module docstring for a jackknife covariance ``J`` (``K`` units) against the
    model's ``S`` (6x6 each): per block ``{ratio: tr J / tr S, limit: its 1 - ALPHA quantile,
    dof: nu, factor: ratio when above limit else 1}``."""
    from scipy.special import gammaincinv  # chi2.ppf(q, nu) = 2 gammaincinv(nu / 2, q): scipy.stats costs seconds

    out = {}
    for name, b in BLOCKS:
        lam = np.clip(np.linalg.eigvalsh(S[b, b]), 0.0, None)
        tr_s = float(lam.sum())
        if not tr_s > 0:
            continue
        nu = (K - 1) * tr_s ** 2 / float(np.sum(lam ** 2))
        ratio, limit = float(np.trace(J[b, b])) / tr_s, float(2.0 * gammaincinv(nu / 2.0, 1 - ALPHA) / nu)
        out[name] = {"ratio": ratio, "limit": limit, "dof": nu, "factor": ratio if ratio > limit else 1.0}
    return out


def inflate(cov: np.ndarray, factors: dict) -> np.ndarray:
    """``cov`` with each block's rows and columns scaled by the square root of its factor (the
    block's variance times the factor; positive semi-definite stays so)."""
    d = np.ones(6)
    for name, b in BLOCKS:
        d[b] = np.sqrt(factors.get(name, {}).get("factor", 1.0))
    return cov * np.outer(d, d)


def inflation_warning(name: str, model: np.ndarray, reported: np.ndarray, units: int, by: str,
                      visible: np.ndarray | None = None) -> str:
    """The warning for a camera whose covariance was inflated (``model``: the model's 6x6,
    ``reported``: the inflated one; ``visible``: the part of the model a jackknife can see, when
    the arm's kinematic share is left out). The factors named are the reported 1-sigma over the
    model's (calibrate.result.inflation_of), as calibration.yaml and the report give them."""
    def sig(c):
        s = sigma_of_covariance(c)
        return s["translation_mm"], s["rotation_deg"]

    m_mm, m_deg = sig(model)
    what = inflation_text(inflation_of(sigma_of_covariance(model), sigma_of_covariance(reported)))
    if visible is None or np.allclose(visible, model):
        than = f"the model's ({m_mm:.3f} mm, {m_deg:.4f} deg"
    else:
        v_mm, v_deg = sig(visible)
        than = (f"the part of the model's a jackknife can see ({v_mm:.3f} mm, {v_deg:.4f} deg; the model's "
                f"whole 1-sigma {m_mm:.3f} mm, {m_deg:.4f} deg also holds the arm's kinematic share, kept as is")
    return (f"camera '{name}': the reported 1-sigma is inflated ({what}) to the jackknife's over {units} {by}, "
            f"which is significantly larger than {than}; a chi-square test "
            f"at {ALPHA:g} false alarms): the data scatter more than independent per-sample errors explain, "
            "most likely the arm's pose-dependent (correlated) error, else wrong intrinsics or a board that "
            "moved; the model's 1-sigma is kept as sigma_model.")


def disagreement_warnings(emp: dict, model: dict[str, np.ndarray]) -> list[str]:
    """A warning per camera whose model and empirical 1-sigma differ by more than DISAGREE x
    (``model``: camera -> 6x6 covariance)."""
    out = []
    for n, e in emp.items():
        c = model.get(n)
        if c is None:
            continue
        m = sigma_of_covariance(c)
        m_mm, m_deg = m["translation_mm"], m["rotation_deg"]
        ratios = [e["translation_mm"] / max(m_mm, 1e-12), e["rotation_deg"] / max(m_deg, 1e-12)]
        hi, lo = max(ratios), min(ratios)
        if hi <= DISAGREE and lo >= 1 / DISAGREE:
            continue
        what = ("larger: the data scatter more than the noise model explains, usually an error the model leaves "
                "out (pose-dependent robot kinematics, wrong intrinsics, a board that moved between views, "
                "a mis-sized board); trust the empirical value" if hi > DISAGREE else
                "smaller: the noise model over-states an error (or the jackknife has too few units to tell)")
        out.append(f"camera '{n}': the model's 1-sigma ({m_mm:.3f} mm, {m_deg:.4f} deg) and the empirical one "
                   f"(jackknife over {e['units']} {e['by']}: {e['translation_mm']:.3f} mm, {e['rotation_deg']:.4f} "
                   f"deg) disagree by more than {DISAGREE:g}x; the empirical one is {what}.")
    return out
