"""Cameras and frames: StereoCamera (OpenCV FileStorage calibration, project, triangulate) and
rigid transforms named by frames (`a_T_b` maps points in frame b to frame a)."""

from demograsp.geometry.camera import StereoCamera
from demograsp.geometry.transforms import apply_transform, invert_transform, make_transform

__all__ = ["StereoCamera", "apply_transform", "invert_transform", "make_transform"]
