"""Live estimates as the session hands them to its observers, for the live view's tests: one
pair whose 1-sigma includes the arm's kinematic accuracy, one whose arm is taken as exact, one
without an estimate yet."""

from __future__ import annotations

import numpy as np
from hybrid_handeye import transforms as tf
from hybrid_handeye.acquire.live_estimate import PairEstimate

MODELLED_ARM = "with the UR5's kinematic accuracy"
EXACT_ARM = "the arm taken as exact (no joint angles in the recording)"


def pair_estimates() -> list[PairEstimate]:
    X = tf.make_T(np.eye(3), [0.01, 0.02, 0.05])
    Y = tf.make_T(np.eye(3), [0.6, -0.1, 0.4])
    modelled = PairEstimate("wrist", "fixed", 20, 2, X=X, Y=Y, sigma_X=(0.05, 0.61234), sigma_Y=(0.04, 0.7),
                            axis_spread=0.4, method="auto", arm=MODELLED_ARM, arm_modelled=True,
                            arm_floor_mm={"wrist": 0.45678, "fixed": 0.5})
    exact = PairEstimate("wrist", "fixed2", 18, 2, X=X, Y=Y, sigma_X=(0.03, 0.08), sigma_Y=(0.02, 0.09),
                         axis_spread=0.4, method="auto", arm=EXACT_ARM)
    pending = PairEstimate("wrist", "fixed3", 2, 1, problem="2 usable samples so far")
    return [modelled, exact, pending]
