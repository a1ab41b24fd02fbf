"""The arm's error model chosen from the data by cross-validated prediction error.

Which model of the arm's reported poses fits a data set is a question the data can answer: a
set whose arm reports its poses exactly (within what the pixels can see) is best solved with
them exact, one whose arm is off by more than that needs them as observations (errors in
variables, calibrate/bundle/robot.py). Every candidate (:data:`CANDIDATES`) is judged the way a
user uses the result: the samples are split into ``folds`` (round robin within each group, in
a seeded random order, so every group keeps training samples); per fold each candidate is solved
on the other folds and predicts the held-out views' corners from their reported arm poses (the
board pose from the training views); the score is the median over held-out views of their RMS
misfit (px).

Choice: the simplest candidate (the order of :data:`CANDIDATES`) unless a more complex one
predicts better by more than :data:`MIN_Z` standard error over the held-out views (Wilcoxon's
signed-rank test of the two models' per-view misfits, paired; the one-standard-error rule of
cross-validation; ranks, as a real set's few views far off would else decide it). A model that
predicts no better than the simpler one does not earn its unknowns. The test is weak where the
held-out views' own arm error dominates their misfit (common to both models, it still enters the
difference), so a small gain may go undetected and the simpler model is kept.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
from hybrid_handeye.calibrate.errors import CalibrationInputError

FOLDS = 5
MIN_Z = 1.0  # a more complex model is taken when it predicts better by this many standard errors (paired)
SEED = 0
# name -> BundleOptions fields; simplest first
CANDIDATES = {
    "exact": {"robot_error": False, "pose_field": False},
    "errors-in-variables": {"robot_error": True, "pose_field": False},
    "smooth": {"robot_error": True, "pose_field": True},
}
_FAST = {"empirical_sigma": False, "check_intrinsics": False, "check_board_scale": False}


@dataclass(frozen=True)
class ModelScore:
    """One candidate's cross-validated prediction: the median over held-out views of their RMS
    misfit (px), the views it predicted, and against the chosen model the paired z of the views'
    misfits (positive: worse than the chosen; None for the chosen itself)."""

    name: str
    rms_px: float
    views: int
    z_vs_chosen: float | None


@dataclass(frozen=True)
class ModelChoice:
    chosen: str
    scores: tuple[ModelScore, ...]
    folds: int
    why: str

    def options(self) -> dict:
        """The BundleOptions fields of the chosen model."""
        return dict(CANDIDATES[self.chosen])

    def to_dict(self) -> dict:
        """calibration.yaml's ``arm_model_choice``."""
        return {"chosen": self.chosen, "why": self.why, "folds": self.folds, "criterion":
                "cross-validated prediction of held-out views from their reported arm poses (median view RMS px)",
                "candidates": {s.name: {"prediction_rms_px": round(s.rms_px, 4), "views": s.views,
                                        **({} if s.z_vs_chosen is None else {"z_vs_chosen": round(s.z_vs_chosen, 2)})}
                               for s in s_sorted(self.scores)}}


def s_sorted(scores):
    return sorted(scores, key=lambda s: list(CANDIDATES).index(s.name))


def folds_of(dataset, k: int = FOLDS, seed: int = SEED) -> list[set[int]]:
    """``k`` disjoint sets of samples covering all: round robin within each group, in a seeded
    random order (each group's samples spread over the folds)."""
    rng = np.random.default_rng(seed)
    out = [set() for _ in range(k)]
    groups: dict[int, list[int]] = {}
    for s, (g, _) in sorted(dataset.samples.items()):
        groups.setdefault(int(g), []).append(s)
    j = 0
    for g in sorted(groups):
        for s in rng.permutation(groups[g]):
            out[j % k].add(int(s))
            j += 1
    return [f for f in out if f]


def _subset(dataset, keep: set):
    return dataclasses.replace(dataset, views=[v for v in dataset.views if v.sample in keep],
                               samples={s: dataset.samples[s] for s in keep})


def predicted_misfit(res, dataset, held_out: set, P_all) -> dict[int, float]:
    """Per held-out view (index into ``dataset.views``) the mean squared misfit (px^2) of its
    corners predicted by ``res`` (a BundleResult from other samples) from its reported arm pose."""
    out = {}
    if res.board_scale and res.board_scale.get("estimated"):  # the solve's board, at its estimated size
        P_all = P_all * float(res.board_scale["factor"])
    for i, v in enumerate(dataset.views):
        if v.sample not in held_out or v.camera not in res.cameras:
            continue
        if res.mounts[v.camera] == "wrist" and v.group not in res.board_poses:
            continue
        if res.mounts[v.camera] == "fixed" and res.T_tcp_board is None and v.group not in res.board_poses:
            continue
        e = res.reproject(v, P_all) - v.corners_px
        out[i] = float(np.mean(np.sum(e * e, axis=1)))
    return out


def cross_validate(dataset, opts, candidates=None, k: int = FOLDS) -> dict[str, dict[int, float]]:
    """Per candidate, every held-out view's mean squared predicted misfit over the folds (views a
    candidate's fold solve failed on are left out for every candidate)."""
    from hybrid_handeye.calibrate.board import object_points
    from hybrid_handeye.calibrate.bundle.adjust import bundle_adjust

    P_all = object_points(dataset.board)[1]
    names = list(candidates or CANDIDATES)
    misfit: dict[str, dict[int, float]] = {n: {} for n in names}
    for fold in folds_of(dataset, k):
        train = _subset(dataset, set(dataset.samples) - fold)
        per = {}
        for n in names:
            o = dataclasses.replace(opts, **{**_FAST, **CANDIDATES[n]})
            try:
                per[n] = predicted_misfit(bundle_adjust(train, o), dataset, fold, P_all)
            except CalibrationInputError:
                per = None
                break
        if per is None:
            continue
        common = set.intersection(*(set(m) for m in per.values()))
        for n in names:
            misfit[n].update({i: per[n][i] for i in common})
    return misfit


def _paired_z(a: np.ndarray, b: np.ndarray) -> float:
    """Wilcoxon's signed-rank z of the paired per-view misfits ``a - b`` (positive: ``a`` is
    worse): ranks, so a few views far off (a bumped board, a wrong detection) weigh as one view
    each, not by their misfit."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    d = d[d != 0]
    n = len(d)
    if n == 0:
        return 0.0
    order = np.argsort(np.abs(d), kind="stable")
    ranks = np.empty(n)
    ranks[order] = np.arange(1, n + 1)
    w = float(np.sum(np.sign(d) * ranks))
    return w / float(np.sqrt(n * (n + 1) * (2 * n + 1) / 6.0))


def choose(misfit: dict[str, dict[int, float]], k: int, how: str | None = None) -> ModelChoice:
    """The rule of the module docstring over :func:`cross_validate`'s misfits (``how``: the folds
    in words; default ``k``-fold)."""
    names = [n for n in CANDIDATES if n in misfit and misfit[n]]
    if not names:
        return ModelChoice(next(iter(CANDIDATES)), (), k, "no view could be predicted; the simplest model")
    views = sorted(misfit[names[0]])
    mse = {n: np.array([misfit[n][i] for i in views]) for n in names}
    chosen = names[0]
    for n in names[1:]:
        if _paired_z(mse[chosen], mse[n]) > MIN_Z:
            chosen = n
    rms = {n: float(np.median(np.sqrt(mse[n]))) for n in names}
    scores = tuple(ModelScore(n, rms[n], len(views), None if n == chosen else _paired_z(mse[n], mse[chosen]))
                   for n in names)
    others = ", ".join(f"{s.name} {s.rms_px:.3f} px (z {s.z_vs_chosen:+.1f})" for s in scores if s.name != chosen)
    folds = how or f"{k}-fold"
    head = f"its held-out views' median RMS is {rms[chosen]:.3f} px ({len(views)} views, {folds}) against {others}"
    if chosen == names[0]:
        why = f"{head}: no more complex model predicts better by {MIN_Z:g} standard error (Wilcoxon), fewest unknowns"
    else:
        why = f"{head}: it predicts better than each simpler model by more than {MIN_Z:g} standard error (Wilcoxon)"
    return ModelChoice(chosen, scores, k, why)


def choose_model(dataset, opts, k: int = FOLDS) -> ModelChoice:
    """Cross-validate every candidate on ``dataset`` with ``opts`` (a BundleOptions) and choose."""
    return choose(cross_validate(dataset, opts, k=k), k)


DEPLOYED_CHOICE = ("exact", "errors-in-variables")  # --arm-model choose: the models whose deployed transforms differ


def choose_by_jackknife(opts, solve, names=DEPLOYED_CHOICE):
    """``(choice, the chosen's result)``: each candidate solved in full by ``solve`` (BundleOptions
    -> its deployed CalibrationResult and that result's cross-validated prediction, or None:
    calibrate/validation.py ``cross_validated``, the deployed transform through the reported poses,
    from its own jackknife's solves) and chosen by :func:`choose`'s rule; no solve beyond the
    candidates' own. The choice is None when a candidate has no jackknife (too few samples); then
    the last candidate's result is returned."""
    solved, misfit, refused, folds = {}, {}, {}, 0
    for n in names:
        try:
            out, cv = solve(dataclasses.replace(opts, **{**CANDIDATES[n], "empirical_sigma": True}))
        except CalibrationInputError as exc:  # this model cannot explain the data (e.g. the board's scale)
            if n == names[-1] and not solved:
                raise
            refused[n] = str(exc).split(". ")[0]
            continue
        solved[n] = out
        if cv is not None:
            folds = cv.folds
            misfit[n] = {(c.camera, s): r * r for c in cv.cameras.values() for s, r in c.view_rms_px}
    if len(misfit) < len(solved) or not misfit:
        return None, solved[list(solved)[-1]]
    if len(solved) == 1:
        (n, m), = misfit.items()
        rms = float(np.median(np.sqrt(list(m.values()))))
        return ModelChoice(n, (ModelScore(n, rms, len(m), None),), folds, "the only model that explains the data: " +
                           "; ".join(f"{k} refused: {why}" for k, why in refused.items())), solved[n]
    common = set.intersection(*(set(m) for m in misfit.values()))
    choice = choose({n: {i: m[i] for i in common} for n, m in misfit.items()}, folds, f"{folds} jackknife solves")
    if refused:
        choice = dataclasses.replace(choice, why=choice.why + "; " + "; ".join(
            f"{n} refused: {why}" for n, why in refused.items()))
    return choice, solved[choice.chosen]
