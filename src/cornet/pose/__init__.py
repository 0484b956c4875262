"""Pose estimation from corners: the RANSAC-like search, refinement and the rendering score."""

from cornet.pose.estimate import PoseHypothesis, PoseSettings, StageTimes, estimate_poses, is_clear

__all__ = ["PoseHypothesis", "PoseSettings", "StageTimes", "estimate_poses", "is_clear"]
