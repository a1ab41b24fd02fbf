"""A robot that reports its pose with error: the views stay rendered from the true T_base_tcp,
the reported T_base_tcp of every sample carries a random 6-dof error (tests of the
errors-in-variables solve)."""

from __future__ import annotations

import dataclasses

import numpy as np
from hybrid_handeye import transforms as tf


def perturb_tcp(dataset, sigma_t_m, sigma_r_rad, rng, frame: str = "base") -> tuple:
    """``(dataset with perturbed reported poses, {sample: true T_base_tcp})``: reported =
    ``[t + dt, exp(dphi) R]`` with ``dt ~ N(0, diag(sigma_t_m)^2)``, ``dphi ~ N(0,
    diag(sigma_r_rad)^2)`` (each a number or one per axis); ``frame="tool"``: the error in the tool
    frame, reported = ``true @ [exp(dphi), dt]`` (an arm whose noise differs per tool axis)."""
    rng = np.random.default_rng(rng)
    st, sr = np.broadcast_to(sigma_t_m, 3), np.broadcast_to(sigma_r_rad, 3)
    true = {s: A for s, (g, A) in dataset.samples.items()}
    rep = {}
    for s, A in true.items():
        dt, E = rng.normal(size=3) * st, tf.exp_so3(rng.normal(size=3) * sr)
        if frame == "tool":
            rep[s] = A @ tf.make_T(E, dt)
            continue
        B = A.copy()
        B[:3, 3] = A[:3, 3] + dt
        B[:3, :3] = E @ A[:3, :3]
        rep[s] = B
    views = [dataclasses.replace(v, T_base_tcp=rep[v.sample]) for v in dataset.views]
    samples = {s: (g, rep[s]) for s, (g, _) in dataset.samples.items()}
    return dataclasses.replace(dataset, views=views, samples=samples), true


def offset_tcp_per_group(dataset, sigma_t_m: float, sigma_r_rad: float, rng):
    """The dataset with pose-dependent (correlated) arm error: every sample of a group (one region
    of the workspace) reports its pose with the same 6-dof error in the tool frame, reported =
    ``true @ [exp(dphi), dt]`` with ``dt ~ N(0, sigma_t_m^2 I3)``, ``dphi ~ N(0, sigma_r_rad^2 I3)``
    per group; the views stay rendered from the true poses."""
    rng = np.random.default_rng(rng)
    groups = sorted({g for g, _ in dataset.samples.values()})
    err = {g: tf.make_T(tf.exp_so3(rng.normal(scale=sigma_r_rad, size=3)), rng.normal(scale=sigma_t_m, size=3))
           for g in groups}
    rep = {s: A @ err[g] for s, (g, A) in dataset.samples.items()}
    views = [dataclasses.replace(v, T_base_tcp=rep[v.sample]) for v in dataset.views]
    return dataclasses.replace(dataset, views=views, samples={s: (g, rep[s]) for s, (g, _) in dataset.samples.items()})
