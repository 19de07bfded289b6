"""The planar biped of Pina Filho & Dutra (Fig. 2, Fig. 10): its kinematics driven by CPG angles
(:mod:`.kinematics`), and the MJX biped walking under CPG + PD control (:mod:`.model`,
:mod:`.walker`, :mod:`.robustness`), with sensory feedback to the CPG (the
pathways of :mod:`.walker`, the phase estimator of :mod:`.feedback`) and the CMA-ES search per
oscillator family and controller (:mod:`.optimise`)."""

import contextlib
import importlib.util
import io
import sys

# MJX prints (to stdout) why its optional Warp backend is absent: without Warp installed that is
# noise on every command, so it is dropped; with Warp, any import failure of it goes to stderr.
_WARP = importlib.util.find_spec("warp") is not None
with contextlib.redirect_stdout(sys.stderr if _WARP else io.StringIO()):
    import mujoco.mjx  # noqa: F401

from .kinematics import FEMUR_M, FOOT_M, TIBIA_M, BipedPose, pose, step_length, walk  # noqa: E402

__all__ = ["FEMUR_M", "FOOT_M", "TIBIA_M", "BipedPose", "pose", "step_length", "walk"]
