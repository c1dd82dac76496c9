"""`tracking.stereo` was split by concept (stereo_match, segment, offset_model, offline); users'
scripts import from `demograsp.tracking.stereo`, so every moved name must still resolve there
to the same object, and a name that never existed must still fail."""

from __future__ import annotations

import importlib

import pytest

MOVED = {
    "stereo_match": ["fundamental_matrix", "epipolar_distance", "match_region", "match_right",
                     "epipolar_box", "is_rectified", "region_disparity", "SGBM_MODE"],
    "segment": ["dense_hand_points", "largest_component", "hand_centroid_3d",
                "hand_posterior_image", "segment_hand_point", "background_gain",
                "principal_frame", "frame_offset", "SEGMENT_CONNECT", "SEGMENT_RADIUS"],
    "offset_model": ["cloud_descriptors", "curl_shortening", "linear_offset_model",
                     "knn_offset_model", "linear_offset_clip", "CLOUD_DESCRIPTORS",
                     "HAND_AXES_RATIO", "PACKAGE_MODEL_PREFIX"],
    "offline": ["track_recording", "HandTrack", "CSV_COLUMNS", "filter_centres",
                "tracking_hints", "hint_tracker_kwargs", "has_segment_cloud",
                "occlusion_depth_scale", "carry_pair_offset", "stuck_since", "estimate_offset",
                "relative_scores", "OCCLUSION_LATERAL", "OFFLINE_PARTICLES"],
}


@pytest.mark.parametrize("module", sorted(MOVED))
def test_moved_names_resolve_from_stereo_to_the_same_objects(module):
    stereo = importlib.import_module("demograsp.tracking.stereo")
    home = importlib.import_module(f"demograsp.tracking.{module}")
    for name in MOVED[module]:
        assert getattr(stereo, name) is getattr(home, name), name


def test_offline_imports_first_and_unknown_names_still_fail():
    """In a fresh interpreter, `offline` (which imports `stereo`) may come first."""
    import subprocess
    import sys

    code = ("import demograsp.tracking.offline as o\n"
            "from demograsp.tracking.stereo import StereoHandTracker, track_recording\n"
            "assert track_recording is o.track_recording\n"
            "assert o.StereoHandTracker is StereoHandTracker\n"
            "try:\n"
            "    from demograsp.tracking.stereo import no_such_name\n"
            "except ImportError:\n"
            "    print('ok')\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
