"""The planar biped of Pina Filho & Dutra (Fig. 2, Fig. 10): its kinematics driven by CPG angles
(:mod:`.kinematics`), and the MJX biped walking under CPG + PD control (:mod:`.model`,
:mod:`.walker`, :mod:`.robustness`, :mod:`.search`)."""

import contextlib
import sys

with contextlib.redirect_stdout(sys.stderr):  # MJX prints why its optional Warp backend is absent
    import mujoco.mjx  # noqa: F401

from .kinematics import FEMUR_M, FOOT_M, TIBIA_M, BipedPose, pose, step_length, walk  # noqa: E402

__all__ = ["FEMUR_M", "FOOT_M", "TIBIA_M", "BipedPose", "pose", "step_length", "walk"]
