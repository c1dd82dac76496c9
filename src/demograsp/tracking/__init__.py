"""Hand tracking (paper §IV-A): EM-like mean shift on colour + LBP histograms, skin initialisation."""

from demograsp.tracking.emshift import EMShiftTracker, TrackState, fixed_point_beta
from demograsp.tracking.skin import HandDetection, find_hand, skin_mask
from demograsp.tracking.stereo import StereoHandTracker  # noqa: F401
from demograsp.tracking.offline import HandTrack, track_recording  # noqa: F401

__all__ = ["EMShiftTracker", "TrackState", "fixed_point_beta", "HandDetection", "find_hand",
           "skin_mask"]
