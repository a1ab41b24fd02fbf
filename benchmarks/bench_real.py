"""Real robots, real cameras: repeatability, held-out prediction, honesty of the 1-sigma, coverage.

No ground truth exists for real data, so per data set (a capture folder) and camera this measures,
for ours (the image-level solve, ``auto``; with ``--exact-arm`` also the solve taking the arm's
poses as exact) and for every OpenCV method -- ``calibrateHandEye`` (Tsai, Park, Horaud, Andreff,
Daniilidis) and ``calibrateRobotWorldHandEye`` (Shah, Li) on PnP board poses -- on the same splits:

- **repeatability**: over ``--splits`` half-splits (the even/odd one, then random ones), the two
  halves' solutions' discrepancy (mm, degrees), RMS over the splits;
- **held-out prediction** (``calibrate/validation.py``): each half's result, the still board
  fitted on that half's views, predicts the other half's corners from their reported arm poses:
  RMS in pixels and in mm at the board, over both directions of every split; and, where a set has
  several groups, leave-one-group-out (the left-out group's board pose from its other views);
- **honest 1-sigma** (ours): discrepancy / the halves' combined 1-sigma ``sqrt(s_a^2 + s_b^2)``
  (target 0.5-2), and the held-out RMS / the RMS the result's error model predicts;
- **coverage**: views our detector finds and the solve uses / views any of OpenCV's detectors
  finds with any of several settings (target 1).

The ratio tables give ours / the best OpenCV method per set, the best chosen afterwards (an
optimistic peer), and their geometric mean over the sets. Sets: the shipped
``recordings/samples/ur5_wrist_chessboard`` and every ``--data DIR`` (a capture folder, or a
directory of them; repeatable; ``--abb DIR`` / ``HANDEYE_ABB_DIR`` kept); a set given but absent
is reported absent. A rig without a wrist camera is solved with the board on the tool. Public
sets to convert: ``benchmarks/real_sets.py``.

    .venv/bin/python benchmarks/bench_real.py [--data DIR ...] [--splits 10] [--raw FILE] [--exact-arm]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from hybrid_handeye import transforms as tf

UR5 = Path(__file__).resolve().parents[1] / "recordings" / "samples" / "ur5_wrist_chessboard"
HANDEYE_METHODS = ("TSAI", "PARK", "HORAUD", "ANDREFF", "DANIILIDIS")
RWHE_METHODS = ("SHAH", "LI")


def opencv_finds(path: Path, spec) -> bool:
    """True when any of OpenCV's detectors, with any of several settings, finds the board."""
    import cv2

    gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if spec.type == "chessboard":
        size = tuple(spec.inner_corners)
        for f in (1 | 2, 1 | 2 | 4, 0, 1):
            if cv2.findChessboardCorners(gray, size, flags=f)[0]:
                return True
        return any(cv2.findChessboardCornersSB(gray, size, flags=f)[0] for f in (2 | 16 | 32, 16 | 32, 2 | 16, 0))
    from hybrid_handeye.calibrate.board import make_board

    for legacy in (spec.legacy_pattern, not spec.legacy_pattern):
        board = make_board(dataclasses.replace(spec, legacy_pattern=legacy))
        for win_max, min_markers in ((23, 2), (53, 2), (23, 1)):
            p = cv2.aruco.DetectorParameters()
            p.adaptiveThreshWinSizeMax = win_max
            c = cv2.aruco.CharucoParameters()
            c.minMarkers = min_markers
            ids = cv2.aruco.CharucoDetector(board, c, p).detectBoard(gray)[1]
            if ids is not None and len(ids) >= 4:
                return True
    return False


def splits(ds, n: int, seed: int = 0) -> list[tuple[frozenset, frozenset]]:
    """``n`` splits of the samples into two halves: the even and the odd samples first, then
    random ones (one split is one draw, so the figures are RMS over the splits)."""
    samples = sorted(ds.samples)
    out = [(frozenset(s for s in samples if s % 2 == 0), frozenset(s for s in samples if s % 2 == 1))]
    rng = np.random.default_rng(seed)
    while len(out) < n:
        a = frozenset(rng.permutation(samples)[: len(samples) // 2].tolist())
        out.append((a, frozenset(samples) - a))
    return out


def pnp_poses(ds) -> dict[tuple[str, int], np.ndarray]:
    """PnP T_cam_board per (camera, sample), computed once per set."""
    from hybrid_handeye.calibrate.detect import estimate_pose
    from hybrid_handeye.recordings.model import Detection

    out = {}
    for v in ds.views:
        intr = ds.cameras[v.camera].intrinsics
        r = estimate_pose(Detection(corner_ids=v.corner_ids, corners_px=v.corners_px), ds.board, intr.K, intr.dist)
        if r is not None:
            out[(v.camera, v.sample)] = r[0]
    return out


def opencv_solutions(ds, pnp, camera: str, tool: bool, keep) -> dict[str, np.ndarray]:
    """Per OpenCV method, the camera's pose (T_tcp_cam, or T_base_cam with the board on the tool)
    from the samples ``keep``."""
    import cv2

    A, B = [], []
    for s in sorted(keep):
        if (camera, s) in pnp:
            A.append(ds.samples[s][1])
            B.append(pnp[(camera, s)])
    out = {}
    G = [tf.inv_T(a) if tool else a for a in A]  # calibrateHandEye: gripper2base (eye-to-hand: base2gripper)
    for m in HANDEYE_METHODS:
        R, t = cv2.calibrateHandEye([g[:3, :3] for g in G], [g[:3, 3] for g in G], [b[:3, :3] for b in B],
                                    [b[:3, 3] for b in B], method=getattr(cv2, f"CALIB_HAND_EYE_{m}"))
        out[m.lower()] = tf.make_T(R, t.ravel())
    # calibrateRobotWorldHandEye: world2cam = gripper2cam . base2gripper . world2base
    H = [a if tool else tf.inv_T(a) for a in A]
    for m in RWHE_METHODS:
        _, _, R, t = cv2.calibrateRobotWorldHandEye([b[:3, :3] for b in B], [b[:3, 3:] for b in B],
                                                    [h[:3, :3] for h in H], [h[:3, 3:] for h in H],
                                                    method=getattr(cv2, f"CALIB_ROBOT_WORLD_HAND_EYE_{m}"))
        out[f"rwhe-{m.lower()}"] = tf.inv_T(tf.make_T(R, t.ravel()))
    return out


def _as_result(camera: str, mount: str, T: np.ndarray, n: int):
    from hybrid_handeye.calibrate.result import CalibrationResult, CameraResult

    return CalibrationResult(cameras={camera: CameraResult(name=camera, mount=mount, T=T)}, method="opencv",
                             samples_used=n)


def _pred(val, camera: str):
    c = val.cameras.get(camera)
    return None if c is None else (c.rms_px, c.rms_mm, c.corners, c.predicted_rms_px, c.predicted_rms_mm)


class Tally:
    """Per (camera, method): the splits' discrepancies and the predictions' squared misfits."""

    def __init__(self):
        self.rep: dict = {}  # key -> [(mm, deg, d/sig mm, d/sig deg)]
        self.pred: dict = {}  # (kind, key) -> [(px, mm, corners, predicted px, predicted mm)]
        self.refused: dict = {}  # variant -> the splits whose halves the solve refused (messages)

    def add_rep(self, key, T1, T2, s1=None, s2=None):
        rot, tr = tf.pose_error(T1, T2)
        z = (None, None)
        if s1 is not None and s2 is not None and s1.sigma_translation_mm:
            z = (tr * 1e3 / np.hypot(s1.sigma_translation_mm, s2.sigma_translation_mm),
                 np.degrees(rot) / np.hypot(s1.sigma_rotation_deg, s2.sigma_rotation_deg))
        self.rep.setdefault(key, []).append((tr * 1e3, np.degrees(rot), *z))

    def add_pred(self, kind, key, p):
        if p is not None:
            self.pred.setdefault((kind, key), []).append(p)

    def summary(self) -> dict:
        rms = lambda v: float(np.sqrt(np.mean(np.square(v)))) if len(v) else None  # noqa: E731
        out = {}
        for key, r in self.rep.items():
            a = np.array([[np.nan if x is None else x for x in row] for row in r], dtype=float)
            out.setdefault(key, {}).update(rep_mm=rms(a[:, 0]), rep_deg=rms(a[:, 1]),
                                           z_mm=rms(a[:, 2]) if np.all(np.isfinite(a[:, 2])) else None,
                                           z_deg=rms(a[:, 3]) if np.all(np.isfinite(a[:, 3])) else None)
        for (kind, key), p in self.pred.items():
            px, mm, n = (np.array([q[i] for q in p], dtype=float) for i in range(3))
            d = {f"{kind}_px": float(np.sqrt(np.sum(px ** 2 * n) / np.sum(n))),
                 f"{kind}_mm": float(np.sqrt(np.sum(mm ** 2 * n) / np.sum(n)))}
            if all(q[3] for q in p):
                pp = np.array([q[3] for q in p], dtype=float)
                d[f"{kind}_ratio"] = float(np.sqrt(np.sum(px ** 2 * n) / np.sum(pp ** 2 * n)))
            out.setdefault(key, {}).update(d)
        return out


CHOSEN = "ours, arm model chosen"  # the variant solved with --arm-model choose


def _ours(ds, keep, args, choose: bool = False):
    from hybrid_handeye.calibrate.pipeline import solve_image_level
    from hybrid_handeye.calibrate.validation import subset

    return solve_image_level(subset(ds, keep), None, args, choose_arm_model=choose)


def _score_split(ds, pnp, halves, tool, variants, tally):
    """Both directions of one split, every method: discrepancy and held-out prediction."""
    from hybrid_handeye.calibrate.errors import CalibrationInputError
    from hybrid_handeye.calibrate.validation import Split, predict_held_out

    mount = "tool" if tool else "static"
    a, b = halves
    for name, args in variants.items():
        try:
            ra, rb = _ours(ds, a, args, name == CHOSEN), _ours(ds, b, args, name == CHOSEN)
        except CalibrationInputError as exc:  # a half the solve refuses: counted, not scored
            tally.refused.setdefault(name, []).append(str(exc)[:200])
            continue
        for cam in ds.cameras:
            if cam in ra.cameras and cam in rb.cameras:
                tally.add_rep((cam, name), ra.T(cam), rb.T(cam), ra.cameras[cam], rb.cameras[cam])
        for res, (tr, te) in ((ra, (a, b)), (rb, (b, a))):
            val = predict_held_out(ds, Split(training=tr, held_out=te), res, mount)
            for cam in ds.cameras:
                tally.add_pred("pred", (cam, name), _pred(val, cam))
    for cam, spec in ds.cameras.items():
        if spec.mount == "fixed" and not tool:
            continue
        sa, sb = opencv_solutions(ds, pnp, cam, tool, a), opencv_solutions(ds, pnp, cam, tool, b)
        for m in sa:
            tally.add_rep((cam, m), sa[m], sb[m])
            for T, (tr, te) in ((sa[m], (a, b)), (sb[m], (b, a))):
                val = predict_held_out(ds, Split(training=tr, held_out=te), _as_result(cam, spec.mount, T, len(tr)),
                                       mount)
                tally.add_pred("pred", (cam, m), _pred(val, cam))


def _score_logo(ds, pnp, tool, variants, tally):
    """Leave one group out (sets with several groups): prediction only."""
    from hybrid_handeye.calibrate.errors import CalibrationInputError
    from hybrid_handeye.calibrate.validation import Split, predict_held_out

    mount = "tool" if tool else "static"
    for g in ds.groups():
        held = frozenset(s for s, (gg, _) in ds.samples.items() if gg == g)
        split = Split(training=frozenset(ds.samples) - held, held_out=held)
        for name, args in variants.items():
            try:
                val = predict_held_out(ds, split, _ours(ds, split.training, args, name == CHOSEN), mount)
            except CalibrationInputError as exc:
                tally.refused.setdefault(name, []).append(str(exc)[:200])
                continue
            for cam in ds.cameras:
                tally.add_pred("logo", (cam, name), _pred(val, cam))
        for cam, spec in ds.cameras.items():
            if spec.mount == "fixed" and not tool:
                continue
            for m, T in opencv_solutions(ds, pnp, cam, tool, split.training).items():
                val = predict_held_out(ds, split, _as_result(cam, spec.mount, T, len(split.training)), mount)
                tally.add_pred("logo", (cam, m), _pred(val, cam))


def measure(name: str, folder: Path, a) -> dict:
    from hybrid_handeye.calibrate.bundle import BundleOptions
    from hybrid_handeye.calibrate.capture_folder import load_capture_folder
    from hybrid_handeye.calibrate.dataset import LoadOptions

    t0 = time.perf_counter()
    params = {"fallbacks": False} if a.no_fallbacks else {}
    ds = load_capture_folder(folder, LoadOptions(detector_params=params, workers=a.workers))
    t_detect = time.perf_counter() - t0
    tool = not any(c.mount == "wrist" for c in ds.cameras.values())
    variants = {"ours": BundleOptions(board_mount="tool" if tool else "static")}
    if a.exact_arm:
        variants["ours, arm exact"] = BundleOptions(board_mount=variants["ours"].board_mount, robot_error=False)
    if a.choose:
        variants[CHOSEN] = variants["ours"]
    found = {(v.camera, v.sample) for v in ds.views}
    images = [(cam, p) for cam in ds.cameras for p in sorted((folder / "images" / cam).iterdir())]
    any_cv = sum(1 for cam, p in images if (cam, int(p.stem)) in found or opencv_finds(p, ds.board))
    from hybrid_handeye.calibrate.errors import CalibrationInputError

    try:
        full = _ours(ds, set(ds.samples), variants["ours"])
        used = sum(int(c.extra.get("views_used", 0)) for c in full.cameras.values())
    except CalibrationInputError:
        used = 0
    pnp = pnp_poses(ds)
    tally = Tally()
    for halves in splits(ds, a.splits):
        _score_split(ds, pnp, halves, tool, variants, tally)
    if len(ds.groups()) > 1:
        _score_logo(ds, pnp, tool, variants, tally)
    return {"set": name, "tool": tool, "samples": len(ds.samples), "images": len(images), "detected": len(found),
            "used": used, "any": any_cv, "t_detect": round(t_detect, 1), "t_total": round(time.perf_counter() - t0, 1),
            "splits": a.splits, "groups": len(ds.groups()), "refused": tally.refused,
            "methods": {f"{cam}|{m}": v for (cam, m), v in tally.summary().items()}}


def find_sets(a) -> list[tuple[str, Path | None]]:
    """``(name, folder or None when absent)``: the shipped UR5, then every --data entry."""
    out = [("ur5_wrist_chessboard", a.ur5 if Path(a.ur5).is_dir() else None)]
    given = list(a.data or []) + ([a.abb] if a.abb else [])
    for d in given:
        d = Path(d)
        if (d / "rig.yaml").is_file():
            out.append((d.name, d))
        elif d.is_dir():
            out.extend((s.name, s) for s in sorted(d.iterdir()) if (s / "rig.yaml").is_file())
        else:
            out.append((d.name, None))
    seen, uniq = set(), []
    for n, f in out:
        key = f.resolve() if f else n
        if key not in seen:
            seen.add(key)
            uniq.append((n, f))
    return uniq


def _cameras(row: dict) -> list[str]:
    """The cameras a set's row has numbers for (its ``methods`` keys are ``camera|method``)."""
    return sorted({k.split("|")[0] for k in row["methods"]})


def _peers(methods: dict, cam: str):
    """``(name, numbers)`` of every OpenCV method measured on camera ``cam`` (ours left out)."""
    for m, v in methods.items():
        c, name = m.split("|", 1)
        if c == cam and not name.startswith("ours"):
            yield name, v


def _best(methods: dict, cam: str, field: str) -> tuple[str, float] | None:
    vals = [(name, v[field]) for name, v in _peers(methods, cam) if v.get(field) is not None]
    return min(vals, key=lambda x: x[1]) if vals else None


def _num(v, d=2) -> str:
    return "-" if v is None else f"{v:.{d}f}"


def _row(r: dict, cam: str, o: dict, b: dict) -> str:
    def fmt(f, d=2):
        return "-" if not b[f] else f"{b[f][1]:.{d}f} ({b[f][0]})"

    def ratio(f):
        return f"{o[f] / b[f][1]:.2f}" if b[f] and o.get(f) else "-"

    return (f"{r['set']}/{cam} | {r['detected']}/{r['used']}/{r['any']} | {_num(o.get('rep_mm'))} / "
            f"{_num(o.get('rep_deg'), 3)} | {fmt('rep_mm')} / {fmt('rep_deg', 3)} | {ratio('rep_mm')} / "
            f"{ratio('rep_deg')} | {_num(o.get('pred_px'))} / {_num(o.get('pred_mm'))} | {fmt('pred_px')} / "
            f"{fmt('pred_mm')} | {ratio('pred_px')} / {ratio('pred_mm')} | {_num(o.get('z_mm'), 1)} / "
            f"{_num(o.get('z_deg'), 1)} | {_num(o.get('pred_ratio'))} | {_num(o.get('logo_px'))} / {fmt('logo_px')}")


RATIOS = ("rep_mm", "rep_deg", "pred_px", "pred_mm")


def _one_peer_for_both(methods: dict, cam: str, b: dict) -> tuple[str, float, float] | None:
    """The OpenCV method nearest both columns' bests at once (repeatability mm, prediction px): its
    name and its two ratios to those bests, each column's best being a different method in general
    (the peer the targets compare with is chosen per column: no single method need reach it)."""
    if not (b.get("rep_mm") and b.get("pred_px")):
        return None
    out = [(name, v["rep_mm"] / b["rep_mm"][1], v["pred_px"] / b["pred_px"][1])
           for name, v in _peers(methods, cam) if v.get("rep_mm") and v.get("pred_px")]
    return min(out, key=lambda x: max(x[1], x[2])) if out else None


def print_peer_oracle(rows: list[dict]) -> None:
    """Per set and camera, the one OpenCV method closest to the per-column bests on both."""
    print("\nthe per-column OpenCV best against one method: set/camera | repeatability best | prediction best | "
          "the method nearest both: its ratios rep mm / pred px")
    for r in rows:
        for cam in _cameras(r):
            b = {f: _best(r["methods"], cam, f) for f in ("rep_mm", "pred_px")}
            one = _one_peer_for_both(r["methods"], cam, b)
            if one:
                print(f"{r['set']}/{cam} | {b['rep_mm'][0]} | {b['pred_px'][0]} | "
                      f"{one[0]}: {one[1]:.2f} / {one[2]:.2f}")


def print_tables(rows: list[dict], variant: str = "ours") -> None:
    print(f"\n{variant}: set/camera | views detected/used/any | rep mm / deg | OpenCV best rep mm / deg | "
          "ratio mm / deg | pred px / mm | OpenCV best pred px / mm | ratio px / mm | d/sig mm / deg | "
          "pred/model | LOGO px / OpenCV")
    ratios: dict[str, list[float]] = {f: [] for f in RATIOS}
    for r in rows:
        for cam in _cameras(r):
            o = r["methods"].get(f"{cam}|{variant}", {})
            if not o:
                continue
            b = {f: _best(r["methods"], cam, f) for f in RATIOS + ("logo_px",)}
            for f in RATIOS:
                if b[f] and o.get(f):
                    ratios[f].append(o[f] / b[f][1])
            print(_row(r, cam, o, b))
        refused = (r.get("refused") or {}).get(variant)
        if refused:
            print(f"  {r['set']}: the solve refused {len(refused)} of {2 * r['splits']} halves, e.g. "
                  f"{refused[0][:120]}")
    gm = {f: float(np.exp(np.mean(np.log(v)))) for f, v in ratios.items() if v}
    print(f"geometric mean of {variant} / OpenCV best over the sets: " +
          ", ".join(f"{f} {v:.2f} (n={len(ratios[f])})" for f, v in gm.items()))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--ur5", type=Path, default=UR5, help="the UR5 wrist chessboard capture folder")
    p.add_argument("--data", type=Path, action="append",
                   help="a capture folder or a directory of capture folders (repeatable)")
    p.add_argument("--abb", type=Path, default=os.environ.get("HANDEYE_ABB_DIR"),
                   help="the ABB fixed-camera ChArUco capture folder; default $HANDEYE_ABB_DIR")
    p.add_argument("--only", action="append", help="measure only this set (name; repeatable)")
    p.add_argument("--no-fallbacks", action="store_true", help="the configured detector only")
    p.add_argument("--workers", type=int, default=1, help="board detection threads (default 1)")
    p.add_argument("--splits", type=int, default=10, help="half-splits (even/odd first, then random; default 10)")
    p.add_argument("--exact-arm", action="store_true", help="also the solve taking the arm's poses as exact")
    p.add_argument("--choose", action="store_true", help="also the solve with the arm model chosen by cross-validation")
    p.add_argument("--raw", type=Path, help="append each set's raw numbers (one JSON line) to this file")
    p.add_argument("--from-raw", type=Path, action="append", help="print the tables of such a file, measure nothing")
    a = p.parse_args(argv)
    rows = [json.loads(line) for f in a.from_raw or [] for line in f.read_text().splitlines() if line.strip()]
    rows = list({r["set"]: r for r in rows}.values())  # the last line of a set wins
    for name, folder in [] if a.from_raw else find_sets(a):
        if a.only and name not in a.only:
            continue
        if folder is None:
            print(f"{name}: absent")
            continue
        print(f"{name}: measuring ({folder})", flush=True)
        r = measure(name, folder, a)
        rows.append(r)
        if a.raw:
            with open(a.raw, "a") as f:
                f.write(json.dumps(r) + "\n")
        print(f"{name}: done in {r['t_total']} s", flush=True)
    for variant in ("ours",) + (("ours, arm exact",) if a.exact_arm else ()) + ((CHOSEN,) if a.choose else ()):
        print_tables(rows, variant)
    print_peer_oracle(rows)
    print("targets: repeatability ratio <= 1 per set (geometric mean <= 0.8), held-out prediction ratio <= 1, "
          "d/sig 0.5-2, pred/model 0.5-2, detected/any = 1")
    return 0


if __name__ == "__main__":
    sys.exit(main())
