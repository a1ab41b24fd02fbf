"""The bundle adjustment's least-squares problem: the unknowns' layout in the parameter vector
(their values: calibrate/bundle/state.py), the reprojection residuals and their analytic
Jacobian, the normal equations (block-arrow, calibrate/lsq.py) and the Levenberg-Marquardt solve.

Parameter layout: the dense part ``x`` is every camera's pose (6 each) and, when refined, its
intrinsics (fx fy cx cy and the first distortion coefficients); the small blocks eliminated by
the Schur complement are the board poses (6 each: one per group, or the one on the tool).

Errors in variables (``noise`` given): each sample's T_base_tcp is an observation too. Its true
pose (``State.tcp``, 6 unknowns per sample whose views depend on it) is pulled towards the
reported one by prior rows ``[t - t_A, log(R R_A^T)]`` weighted ``(sigma_px / sigma_robot)^2``
(the pixel rows weigh 1). A corner then touches its camera, its board pose and its sample's
tcp; the per-sample tcp poses are the eliminated blocks (there are many) and the board poses
join the dense part (one per group).
Observations are grouped into blocks that share their columns (one camera, one board pose);
each block adds its rows to the normal system with :meth:`lsq.BlockArrow.add`, so another kind
of unknown (another dense part, more small blocks) and another residual group (own weights) go
in by their own blocks.

Pose perturbations: ``t = t_est + dt`` (additive, parent frame), ``R = exp(dphi) R_est`` (left).
"""

from __future__ import annotations

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.calibrate.bundle.camera import project_normalized
from hybrid_handeye.calibrate.bundle.convergence import SolveInfo
from hybrid_handeye.calibrate.bundle.kinematic import KinematicTerms
from hybrid_handeye.calibrate.bundle.noise import NoiseLevels
from hybrid_handeye.calibrate.bundle.options import N_REFINED_DIST, BundleOptions
from hybrid_handeye.calibrate.bundle.robot import _chain, _cross_rows
from hybrid_handeye.calibrate.bundle.state import State
from hybrid_handeye.calibrate.lsq import BlockArrow, robust_weights
from hybrid_handeye.recordings.rig import CameraIntrinsics

# ---------------------------------------------------------------------------------------------- the problem

class Problem(KinematicTerms):
    def __init__(self, dataset, opts: BundleOptions, active: np.ndarray, state: State, P_all: np.ndarray,
                 scale: float = 1.0, keep: dict | None = None, noise: NoiseLevels | None = None):
        """``noise``: the levels (calibrate/bundle/noise.py) to treat the arm's poses as
        observations (None: exact, the plain bundle adjustment)."""
        self.opts = opts
        self.noise = noise
        self.scale = float(scale)
        views = dataset.views
        self.cam_names = sorted({views[i].camera for i in np.nonzero(active)[0]})
        self.mounts = {n: dataset.cameras[n].mount for n in self.cam_names}
        tool = opts.board_mount == "tool"
        self.board_keys = ["tool"] if tool else sorted({views[i].group for i in np.nonzero(active)[0]})
        self.view_idx = np.nonzero(active)[0]
        vs, kind = self._observations(dataset, keep or {}, P_all)
        self.eiv = noise is not None
        self._tcp_poses(state, vs, kind)
        self.M = len(self.P)
        self.cam_rows = [np.nonzero(self.ci == k)[0] for k in range(len(self.cam_names))]
        self._layout(state)
        self._blocks()
        self.state = state
        self._kin_init(dataset, state)

    def _observations(self, dataset, keep: dict, P_all: np.ndarray) -> tuple[list[int], list[int]]:
        """One row per observed corner (its camera, board, view, board point, pixel); returns each
        local view's sample and kind."""
        views = dataset.views
        tool = self.opts.board_mount == "tool"
        cidx = {n: k for k, n in enumerate(self.cam_names)}
        bidx = {k: j for j, k in enumerate(self.board_keys)}
        ci, bi, vi, P, uv, local_idx, cid = [], [], [], [], [], [], []
        Mb, nb, kind, vs = [], [], [], []
        for local, i in enumerate(self.view_idx):
            v = views[i]
            sel = np.nonzero(keep[i])[0] if i in keep else np.arange(len(v.corner_ids))
            n = len(sel)
            A = v.T_base_tcp
            kind.append(2 if tool else (1 if self.mounts[v.camera] == "wrist" else 0))
            vs.append(int(v.sample))
            M, t = _chain(A, kind[-1])
            Mb.append(M)
            nb.append(t)
            ci.append(np.full(n, cidx[v.camera]))
            bi.append(np.full(n, bidx["tool" if tool else v.group]))
            vi.append(np.full(n, local))
            P.append(P_all[v.corner_ids[sel]])
            cid.append(v.corner_ids[sel])
            uv.append(v.corners_px[sel])
            local_idx.append(sel)
        self.ci = np.concatenate(ci)
        self.bi = np.concatenate(bi)
        self.vi = np.concatenate(vi)
        self.P = np.concatenate(P)
        self.uv = np.concatenate(uv)
        self.corner_idx = np.concatenate(local_idx)  # index of each observation within its view
        self.cid = np.concatenate(cid).astype(int)  # board corner id of each observation
        self.repeat_rho: dict[str, float] = {}
        self.n_corners = {int(i): len(dataset.views[i].corner_ids) for i in self.view_idx}
        self.Mb = np.asarray(Mb)[self.vi]
        self.nb = np.asarray(nb)[self.vi]
        self.view_kind = np.asarray(kind)  # per local view: 0 fixed camera, static board; 1 wrist; 2 board on tool
        self.view_sample = np.asarray(vs)
        self.A_view = np.array([views[i].T_base_tcp for i in self.view_idx])
        return vs, kind

    def _tcp_poses(self, state: State, vs: list[int], kind: list[int]) -> None:
        # errors in variables: the samples whose views depend on the arm's pose get a tcp block
        self.tcp_samples = sorted({s for s, k in zip(vs, kind) if k}) if self.eiv else []
        self.A_tcp = {s: self.A_view[list(vs).index(s)] for s in self.tcp_samples}
        self._A_stack = np.array([self.A_tcp[s_] for s_ in self.tcp_samples]).reshape(-1, 4, 4)
        for s_ in self.tcp_samples:
            state.tcp.setdefault(s_, self.A_tcp[s_].copy())
        tix = {s_: j for j, s_ in enumerate(self.tcp_samples)}
        self.view_tcp = np.array([tix.get(s_, -1) if k else -1 for s_, k in zip(vs, kind)], dtype=int)

    def _layout(self, state: State) -> None:
        """The parameter layout: cameras, intrinsics, board poses, tcp poses (each block's offset)."""
        self.refine = self.opts.refine_intrinsics
        self.n_dist = {n: min(len(state.intr[n].dist), N_REFINED_DIST) for n in self.cam_names}
        off = 0
        self.cam_off, self.board_off, self.intr_off = {}, {}, {}
        for n in self.cam_names:
            self.cam_off[n] = off
            off += 6
        if self.refine:
            for n in self.cam_names:
                self.intr_off[n] = off
                off += 4 + self.n_dist[n]
        if not self.eiv:
            self.nc = off  # camera-side parameters (dense); then one 6-block per board pose (Schur)
        for k in self.board_keys:
            self.board_off[k] = off
            off += 6
        if self.eiv:
            self.nc = off  # cameras, intrinsics and board poses (dense); then one 6-block per tcp pose
        self.tcp_off = {}
        for s_ in self.tcp_samples:
            self.tcp_off[s_] = off
            off += 6
        self.n_params = off

    def _blocks(self) -> None:
        """The blocks of observations sharing one column set: (camera, board[, tcp pose])."""
        ot = self.view_tcp[self.vi] + 1
        keys = (self.ci * len(self.board_keys) + self.bi) * (len(self.tcp_samples) + 1) + ot
        order = np.argsort(keys, kind="stable")
        ks, starts = np.unique(keys[order], return_index=True)
        bounds = list(starts) + [len(order)]
        self.blocks = []
        for j, k in enumerate(ks):
            rows = order[bounds[j]:bounds[j + 1]]
            cb, t1 = divmod(int(k), len(self.tcp_samples) + 1)
            c, b = divmod(cb, len(self.board_keys))
            n = self.cam_names[c]
            cols = list(range(self.cam_off[n], self.cam_off[n] + 6))
            cols += list(range(self.board_off[self.board_keys[b]], self.board_off[self.board_keys[b]] + 6))
            if self.refine:
                cols += list(range(self.intr_off[n], self.intr_off[n] + 4 + self.n_dist[n]))
            if t1:
                o = self.tcp_off[self.tcp_samples[t1 - 1]]
                cols += list(range(o, o + 6))
            self.blocks.append((rows, np.array(cols), c))

    # -- evaluation
    def _geometry(self, st: State):
        Rc = np.array([st.cams[n][:3, :3] for n in self.cam_names])
        tc = np.array([st.cams[n][:3, 3] for n in self.cam_names])
        Rb = np.array([st.boards[k][:3, :3] for k in self.board_keys])
        tb = np.array([st.boards[k][:3, 3] for k in self.board_keys])
        w = np.einsum("mij,mj->mi", Rb[self.bi], self.P)
        Mb, nb = self._chains(st)
        p_par = np.einsum("mij,mj->mi", Mb, w + tb[self.bi]) + nb
        q = p_par - tc[self.ci]
        RcT = np.swapaxes(Rc, 1, 2)[self.ci]
        p_cam = np.einsum("mij,mj->mi", RcT, q)
        return w, q, RcT, p_cam

    def _chains(self, st: State):
        """Per observation, the map of a point from the board's parent to the camera's parent."""
        if not self.eiv:
            return self.Mb, self.nb
        Ms, ns = zip(*(_chain(st.tcp.get(int(s_), A), k) if k else (np.eye(3), np.zeros(3))
                       for s_, A, k in zip(self.view_sample, self.A_view, self.view_kind)))
        return np.asarray(Ms)[self.vi], np.asarray(ns)[self.vi]

    def _project(self, st: State, p_cam: np.ndarray):
        z = np.where(p_cam[:, 2] > 1e-6, p_cam[:, 2], 1e-6)
        xn = p_cam[:, :2] / z[:, None]
        uv = np.empty((self.M, 2))
        for k, n in enumerate(self.cam_names):
            rows = self.cam_rows[k]
            intr = st.intr[n]
            uv[rows] = project_normalized(xn[rows], intr.K, intr.dist)
        return xn, z, uv

    def residuals(self, st: State) -> np.ndarray:
        _, _, _, p_cam = self._geometry(st)
        _, _, uv = self._project(st, p_cam)
        return uv - self.uv

    def _weights(self, r: np.ndarray):
        return robust_weights(np.sqrt(np.sum(r * r, axis=1)), self.opts.loss, self.scale)

    def cost(self, st: State) -> float:
        c = self._weights(self.residuals(st))[1]
        if self.tcp_samples:
            c += 0.5 * float(np.sum(self.prior_weights() * self.prior_residuals(st) ** 2)) + self.kin_cost(st)
        return c

    def jacobian(self, st: State):
        w, q, RcT, p_cam = self._geometry(st)
        xn, z, uv = self._project(st, p_cam)
        r = uv - self.uv
        # d pixel / d normalised point, by central differences of the camera model
        eps = 1e-6
        Jp = np.empty((self.M, 2, 2))
        for k, n in enumerate(self.cam_names):
            rows = self.cam_rows[k]
            K, d = st.intr[n].K, st.intr[n].dist
            for a in range(2):
                dx = np.zeros(2)
                dx[a] = eps
                Jp[rows, :, a] = (project_normalized(xn[rows] + dx, K, d)
                                  - project_normalized(xn[rows] - dx, K, d)) / (2 * eps)
        iz = 1.0 / z
        Jn = np.zeros((self.M, 2, 3))
        Jn[:, 0, 0] = iz
        Jn[:, 1, 1] = iz
        Jn[:, 0, 2] = -xn[:, 0] * iz
        Jn[:, 1, 2] = -xn[:, 1] * iz
        Jpc = Jp @ Jn
        Jr = Jpc @ RcT  # d pixel / d point in the camera's parent frame
        JG = Jr @ self._chains(st)[0]  # d pixel / d point in the board's parent frame
        J_cam = np.concatenate([-Jr, _cross_rows(Jr, q)], axis=2)
        J_brd = np.concatenate([JG, -_cross_rows(JG, w)], axis=2)
        parts = [J_cam, J_brd]
        if self.refine:
            nd = max(self.n_dist.values())
            J_int = np.zeros((self.M, 2, 4 + nd))
            for k, n in enumerate(self.cam_names):
                rows = self.cam_rows[k]
                K, d = st.intr[n].K, st.intr[n].dist
                # u = fx xd' + cx, v = fy yd' + cy (xd', yd' after distortion)
                xd = (uv[rows, 0] - K[0, 2]) / K[0, 0]
                yd = (uv[rows, 1] - K[1, 2]) / K[1, 1]
                J_int[rows, 0, 0] = xd
                J_int[rows, 1, 1] = yd
                J_int[rows, 0, 2] = 1.0
                J_int[rows, 1, 3] = 1.0
                for j in range(self.n_dist[n]):
                    h = 1e-7
                    dp, dm = d.copy(), d.copy()
                    dp[j] += h
                    dm[j] -= h
                    J_int[rows, :, 4 + j] = (project_normalized(xn[rows], K, dp)
                                             - project_normalized(xn[rows], K, dm)) / (2 * h)
            parts.append(J_int)
        if self.tcp_samples:
            parts.append(self._tcp_jacobian(st, Jr, JG, w))
        return r, parts

    def normal_equations(self, st: State, inliers_only: bool = False, extra_weights: np.ndarray | None = None):
        """``(normal, cost, r, weights)`` of the reweighted problem at ``st`` (``normal``: the
        block-arrow normal system); with ``inliers_only`` the weights are 1 for corners the loss
        keeps (weight >= 0.5), else 0; ``extra_weights`` (M,) multiply them."""
        r, parts = self.jacobian(st)
        self.state_eval = st
        wts, cost = self._weights(r)
        if self.tcp_samples:
            cost += 0.5 * float(np.sum(self.prior_weights() * self.prior_residuals(st) ** 2)) + self.kin_cost(st)
        if inliers_only:
            wts = (wts >= 0.5).astype(float)
        if extra_weights is not None:
            wts = wts * extra_weights
        normal = self._assemble(r, parts, wts)
        self._ne = (r, parts, wts)  # the last evaluation, for the checks after the covariance
        return normal, cost, r, wts

    def _assemble(self, r, parts, wts) -> BlockArrow:
        """The normal system ``(J^T W J, J^T W r)`` from the Jacobian blocks and per-observation
        weights: per (camera, board) block, its camera and intrinsics columns into the dense part,
        its board columns into the board's small block."""
        normal = BlockArrow.zeros(self.nc, len(self.tcp_samples) if self.eiv else len(self.board_keys))
        for rows, cols, c in self.blocks:
            J = self._block_jacobian(parts, rows, c)
            xsel = cols < self.nc
            wcols = cols[~xsel]
            j = int(wcols[0] - self.nc) // 6 if len(wcols) else None
            normal.add(cols[xsel], j, J[:, xsel], J[:, ~xsel] if j is not None else None, np.repeat(wts[rows], 2),
                       r[rows].reshape(-1))
        if self.tcp_samples:
            self.add_prior(normal, self.state_eval)
        return normal

    def column_vector(self, rows_h: np.ndarray, parts) -> np.ndarray:
        """``J^T h`` over all unknowns for per-observation pixel vectors ``h`` (M, 2)."""
        out = np.zeros(self.n_params)
        for rows, cols, c in self.blocks:
            out[cols] += self._block_jacobian(parts, rows, c).T @ rows_h[rows].reshape(-1)
        return out

    def _block_jacobian(self, parts, rows, c) -> np.ndarray:
        """(2 len(rows), len(cols)) Jacobian of one block's pixel rows over its own columns."""
        mats = [parts[0][rows], parts[1][rows]]
        if self.refine:
            mats.append(parts[2][rows][:, :, :4 + self.n_dist[self.cam_names[c]]])
        if self.view_tcp[self.vi[rows[0]]] >= 0:
            mats.append(parts[-1][rows])
        return np.concatenate(mats, axis=2).reshape(2 * len(rows), -1)

    def apply(self, st: State, dx: np.ndarray) -> State:
        new = State(dict(st.cams), dict(st.boards), dict(st.intr), dict(st.tcp), st.kin)
        if self.kin_estimate:
            new.kin = st.kin + dx[self.n_params:]
        for s_, o in self.tcp_off.items():
            new.tcp[s_] = _retract(st.tcp[s_], dx[o:o + 6])
        for n, o in self.cam_off.items():
            new.cams[n] = _retract(st.cams[n], dx[o:o + 6])
        for k, o in self.board_off.items():
            new.boards[k] = _retract(st.boards[k], dx[o:o + 6])
        for n, o in self.intr_off.items():
            I = st.intr[n]
            K = I.K.copy()
            d = I.dist.copy()
            K[0, 0] += dx[o]
            K[1, 1] += dx[o + 1]
            K[0, 2] += dx[o + 2]
            K[1, 2] += dx[o + 3]
            d[:self.n_dist[n]] += dx[o + 4:o + 4 + self.n_dist[n]]
            new.intr[n] = CameraIntrinsics(size=I.size, K=K, dist=d)
        return new

    def solve(self, max_iterations: int, on_step=None) -> SolveInfo:
        """Levenberg-Marquardt; ``on_step(iteration, rms_px)`` after each accepted step (progress)."""
        st = self.state
        normal, cost, r, _ = self.normal_equations(st)
        rms0 = float(np.sqrt(np.mean(np.sum(r * r, axis=1))))
        lam = 1e-4
        history = [cost]
        converged = False
        it = 0
        while it < max_iterations:
            it += 1
            improved = False
            for _ in range(12):
                dx = self._step(normal, lam)
                trial = self.apply(st, dx)
                c_new = self.cost(trial)
                if np.isfinite(c_new) and c_new < cost:
                    improved = True
                    break
                lam *= 6.0
            if not improved:
                converged = True
                break
            rel = (cost - c_new) / max(cost, 1e-300)
            st = trial
            lam = max(lam / 4.0, 1e-9)
            normal, cost, r, _ = self.normal_equations(st)
            history.append(cost)
            if on_step is not None:
                on_step(len(history) - 1, float(np.sqrt(np.mean(np.sum(r * r, axis=1)))))
            if rel < 1e-10 or np.max(np.abs(dx)) < 1e-12:
                converged = True
                break
        self.state = st
        self._final = (normal, cost, r)
        rms = float(np.sqrt(np.mean(np.sum(r * r, axis=1))))
        # iterations: the accepted steps (a last try that found no better cost changes nothing), so
        # cost_history holds iterations + 1 values
        return SolveInfo(iterations=len(history) - 1, converged=converged, initial_rms_px=rms0, final_rms_px=rms,
                         cost_history=tuple(float(c) for c in history))

    def corner_outliers(self, threshold_px: float) -> tuple[dict[int, np.ndarray], np.ndarray]:
        """``({dataset view: mask over its corners}, mask over observations)`` of the corners whose
        residual norm exceeds ``threshold_px``."""
        r = self._final[2]
        e = np.sqrt(np.sum(r * r, axis=1))
        out = {}
        obs = e > threshold_px
        for o in np.nonzero(obs)[0]:
            i = int(self.view_idx[self.vi[o]])
            if i not in out:
                out[i] = np.zeros(self.n_corners[i], dtype=bool)
            out[i][self.corner_idx[o]] = True
        return out, obs

    def robust_sigma(self) -> float:
        """Per-coordinate corner noise from the median residual norm (2D Gaussian: median |r| =
        1.1774 sigma)."""
        r = self._final[2]
        return float(np.median(np.sqrt(np.sum(r * r, axis=1))) / 1.1774)

    def view_rms_all(self, usable: np.ndarray, exclude: np.ndarray | None = None) -> np.ndarray:
        """RMS reprojection error per dataset view at the solution (nan: not in the problem),
        leaving out the observations ``exclude`` marks."""
        out = np.full(len(usable), np.nan)
        r = self._final[2]
        w = np.ones(self.M) if exclude is None else (~exclude).astype(float)
        e2 = np.sum(r * r, axis=1) * w
        s = np.bincount(self.vi, weights=e2, minlength=len(self.view_idx))
        c = np.bincount(self.vi, weights=w, minlength=len(self.view_idx))
        out[self.view_idx] = np.sqrt(s / np.maximum(c, 1))
        return out

    def view_reprojections(self) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """Per dataset view in the problem, at the solution: ``(corner index within the view,
        reprojected pixels)`` of every corner the solve used, through its own state (the arm's
        estimated poses and kinematic corrections, the refined intrinsics)."""
        pred = self.uv + self._final[2]
        out = {}
        for local, i in enumerate(self.view_idx):
            rows = np.nonzero(self.vi == local)[0]
            out[int(i)] = (self.corner_idx[rows].copy(), pred[rows].copy())
        return out

    def covariance(self):
        """Covariances at the solution, ``s^2 (J^T J)^-1`` over the inlier corners (the robust
        loss's down-weighting would shrink both s^2 and J^T J), blocks by the Schur complement."""
        normal, _, r, inl = self.normal_equations(self.state, inliers_only=True)
        dof = 2 * int(inl.sum()) - self.n_params
        s2 = float(np.sum(inl * np.sum(r * r, axis=1)) / max(dof, 1))
        rep = self._rep = self.repeat_weights(r, inl)
        if np.any(rep < 1.0):
            parts = self._ne[1]
            normal = self._assemble(r, parts, inl * rep)
            self._ne = (r, parts, inl * rep)
        self._final = (normal,) + self._final[1:]
        out = {}
        if normal.is_rank_deficient():
            return out, float(np.sqrt(s2)), False
        Scov, _, Cb, _ = normal.inverse_blocks(check_rank=False)
        if self.eiv:  # the weights hold the noise levels: cov = sigma_px^2 H^-1
            self._vc = (Cb, float(np.sum(inl * np.sum(r * r, axis=1))), 2 * int(inl.sum()))
            s2 = self.noise.pixel_px ** 2
        for n, o in self.cam_off.items():
            out[("cam", n)] = s2 * Scov[o:o + 6, o:o + 6]
        for n, o in self.intr_off.items():
            m = 4 + self.n_dist[n]
            out[("intr", n)] = np.sqrt(np.maximum(np.diag(s2 * Scov[o:o + m, o:o + m]), 0.0)).tolist()
        for j, k in enumerate(self.board_keys):
            o = self.board_off[k]
            out[("board", k)] = s2 * (Scov[o:o + 6, o:o + 6] if self.eiv else Cb[j])
        return out, float(np.sqrt(s2)), True

    def repeat_weights(self, r: np.ndarray, inl: np.ndarray) -> np.ndarray:
        """Weights (M,) that count a fixed camera's repeated views of one static board pose as
        the independent information they hold. Within a group a fixed camera sees the same
        picture every sample: the detector's error of a corner repeats (identical frames repeat
        it exactly), so n views are not n independent measurements. With the within-group
        correlation ``rho`` of a corner's residuals (estimated from the cluster means), each of
        the c observations of a (group, corner) weighs ``1 / (1 + (c - 1) rho)``."""
        w = np.ones(self.M)
        self.repeat_rho = {}
        if self.opts.board_mount == "tool":
            return w
        for k, n in enumerate(self.cam_names):
            if self.mounts[n] != "fixed":
                continue
            rows = self.cam_rows[k][inl[self.cam_rows[k]] > 0]
            if len(rows) < 8:
                continue
            _, inv, cnt = np.unique(self.bi[rows] * (int(self.cid.max()) + 1) + self.cid[rows], return_inverse=True,
                                    return_counts=True)
            mean = np.stack([np.bincount(inv, weights=r[rows, a]) for a in range(2)], axis=1) / cnt[:, None]
            multi = cnt >= 2
            if not np.any(multi):
                continue
            sig2 = float(np.mean(np.sum(r[rows] ** 2, axis=1)))
            if sig2 <= 0:
                continue
            num = float(np.sum(cnt[multi] * np.sum(mean[multi] ** 2, axis=1) - sig2))
            rho = float(np.clip(num / (sig2 * np.sum(cnt[multi] - 1)), 0.0, 1.0))
            self.repeat_rho[n] = rho
            w[rows] = 1.0 / (1.0 + (cnt[inv] - 1) * rho)
        return w

def _retract(T: np.ndarray, d: np.ndarray) -> np.ndarray:
    out = T.copy()
    out[:3, 3] = T[:3, 3] + d[:3]
    out[:3, :3] = tf.exp_so3(d[3:6]) @ T[:3, :3]
    return out

