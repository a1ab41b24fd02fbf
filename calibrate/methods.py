"""The solve methods ``handeye calibrate --method`` names, and the one place ``auto`` is resolved.

- ``auto`` (the default): the most accurate estimator the input allows. On a recording, a
  capture folder or a ROS 2 bag that is the image-level bundle adjustment (calibrate.bundle),
  whose result says ``method: auto``; a pose table has no pixels, so there it is ``ml``.
- ``ml``: the pose-level maximum likelihood (calibrate.solvers.ml: closed form, then one board
  pose per group, robust loss, noise estimated, covariance), on a pose table or on the PnP
  board poses of a recording's first wrist and fixed camera (the live estimate's solve).
- ``closed-form``, ``paper``, ``two-step``: the other pose-level solvers (calibrate.solvers).

Import-free: the command line builds its parser from it.
"""

from __future__ import annotations

AUTO = "auto"  # the image-level bundle adjustment where there are images
ML = "ml"
POSE_METHODS = (ML, "closed-form", "paper", "two-step")
METHODS = (AUTO, *POSE_METHODS)


def resolve(method: str, images: bool) -> str:
    """The method that runs for ``--method method`` on an input with (``images``) or without
    pixels: ``auto`` is the bundle adjustment (``"auto"``) or ``ml``; any other name is itself."""
    return AUTO if method == AUTO and images else ML if method == AUTO else method


__all__ = ["AUTO", "METHODS", "ML", "POSE_METHODS", "resolve"]
