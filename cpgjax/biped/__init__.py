"""The planar biped of Pina Filho & Dutra (Fig. 2, Fig. 10): kinematics driven by CPG angles."""

from .kinematics import FEMUR_M, FOOT_M, TIBIA_M, BipedPose, pose, step_length, walk

__all__ = ["FEMUR_M", "FOOT_M", "TIBIA_M", "BipedPose", "pose", "step_length", "walk"]
