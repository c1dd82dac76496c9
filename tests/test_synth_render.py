"""Studio rendering: calibration against a rendered marker, hand mask, table/hand colours."""

from __future__ import annotations

import cv2
import mujoco
import numpy as np
import pytest

from demograsp.geometry.transforms import apply_transform, invert_transform
from demograsp.synth import hand, motion
from demograsp.synth import world as W
from demograsp.synth.meshes import box_mesh
from demograsp.synth.studio import StudioRenderer, mask_moments, sample_appearance, \
    sample_placement
from demograsp.synth.textures import ATLAS_LAYOUT


@pytest.fixture(scope="module")
def renderer():
    rng = np.random.default_rng(5)
    cams = W.StudioCameras(size=(203, 151))                 # odd sizes on purpose
    r = StudioRenderer(sample_placement(rng), cams, sample_appearance(rng, "medium", "blue"))
    yield r, cams
    r.close()


def test_calibration_matches_the_renderer(renderer):
    """A small sphere rendered at random 3D points: its mask centroid is within 0.5 px of the
    point projected with the calibration the studio writes (both views)."""
    r, cams = renderer
    # the hand at rest near the demonstrator, out of the markers' lines of sight
    r.poser.pose(r.data, np.array([0.9, 0.2, 0.06]), motion.hand_frame(*motion.REST_ORIENTATION),
                 hand.posture_vector("open"))
    stereo = cams.stereo_camera()
    left_T_robot = invert_transform(cams.robot_T_left)
    rng = np.random.default_rng()
    errs = []
    for _ in range(12):
        p = np.array([rng.uniform(0.35, 0.8), rng.uniform(-0.2, 0.2), rng.uniform(0.25, 0.4)])
        cents = r.marker_centroids(p)
        for view, (x, y, area) in zip(("left", "right"), cents):
            uv = stereo.project(apply_transform(left_T_robot, p), view)[0]
            if area >= 4 and 2 < uv[0] < 200 and 2 < uv[1] < 148:
                errs.append(np.hypot(x - uv[0], y - uv[1]))
    assert len(errs) >= 12
    assert max(errs) < 0.5, max(errs)


def test_stereo_geometry():
    cams = W.StudioCameras(size=(320, 240))
    st = cams.stereo_camera()
    assert np.isclose(st.baseline, cams.baseline)
    assert np.allclose(st.R, np.eye(3), atol=1e-12)
    assert st.T[0] < 0                                       # right camera on the left's +x
    T = cams.robot_T_left
    assert np.allclose(T[:3, 3], W.scene.HEAD_LEFT_EYE)
    # the table centre is in view of both cameras
    c = np.array([*W.scene.TABLE_CENTER_XY, 0.0])
    for view in ("left", "right"):
        uv = st.project(apply_transform(invert_transform(T), c), view)[0]
        assert 0 < uv[0] < 320 and 0 < uv[1] < 240


def test_hand_mask_follows_the_hand(renderer):
    r, cams = renderer
    stereo = cams.stereo_camera()
    R = motion.hand_frame(*motion.GRASP_ORIENTATION["spherical"])
    areas = []
    for p in (np.array([0.75, 0.10, 0.15]), np.array([0.65, -0.05, 0.2])):
        _, masks = r.render(p, R, hand.preshape("spherical", 0.3))
        uv = stereo.project(apply_transform(invert_transform(cams.robot_T_left), p))[0]
        mx, my, cxx, cxy, cyy, area = mask_moments(masks[0])
        assert area > 50
        assert np.hypot(mx - uv[0], my - uv[1]) < 3 * np.sqrt(max(cxx, cyy))
        areas.append(area)
    # the hand is a connected blob, not the face or the table
    n, _ = cv2.connectedComponents(masks[0].astype(np.uint8))
    assert n - 1 <= 3


def test_table_hue_overlaps_the_hand(renderer):
    """Fig. 4's difficulty: hue-only histograms of the table and the hand overlap (high
    Bhattacharyya coefficient), those of the sleeve and the hand do not."""
    r, _ = renderer
    R = motion.hand_frame(*motion.GRASP_ORIENTATION["spherical"])
    rgb, masks = r.render(np.array([0.72, 0.05, 0.12]), R, hand.preshape("spherical", 0.5))
    seg = r.last_seg[0]
    hue = cv2.cvtColor(rgb[0], cv2.COLOR_BGR2HSV)[..., 0]
    gid = lambda n: mujoco.mj_name2id(r.model, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731

    def hist(m):
        h = np.bincount(hue[m].astype(int) * 16 // 180, minlength=16).astype(float)
        return h / h.sum()

    hand_h = hist(masks[0])
    bc_table = np.sum(np.sqrt(hand_h * hist(seg == gid("table"))))
    bc_sleeve = np.sum(np.sqrt(hand_h * hist(np.isin(seg, [gid("forearm"), gid("upper_arm")]))))
    assert bc_table > 0.6, bc_table
    assert bc_sleeve < 0.3, bc_sleeve


def test_box_mesh_faces_point_outward():
    m = box_mesh((0.1, 0.2, 0.3), ATLAS_LAYOUT["box"], base_at_origin=False)
    v = m.vertex
    for f in m.face:
        a, b, c = v[f]
        n = np.cross(b - a, c - a)
        assert n @ ((a + b + c) / 3) > 0                   # normal away from the centre
    assert m.texcoord.min() >= 0 and m.texcoord.max() <= 1


def test_face_and_objects_in_view(renderer):
    """The demonstrator's face (a skin-coloured distractor) and all three objects are in
    both views."""
    r, _ = renderer
    R = motion.hand_frame(*motion.REST_ORIENTATION)
    r.render(np.array([0.9, 0.2, 0.06]), R, hand.posture_vector("open"))
    for seg in r.last_seg:
        for name in ("head", "obj_bottle", "obj_box", "obj_book"):
            gid = mujoco.mj_name2id(r.model, mujoco.mjtObj.mjOBJ_GEOM, name)
            assert (seg == gid).sum() > 40, name


def test_pinch_brings_thumb_and_index_together(renderer):
    """Fingertip positions from MuJoCo's kinematics: in the pinch the thumb and index tips
    nearly touch, in the open hand they are far apart."""
    r, _ = renderer
    m, d = r.model, r.data

    def tip_gap(q):
        r.poser.pose(d, np.zeros(3), np.eye(3), q)
        pts = []
        for body, length in (("hand_index3", hand.FINGERS["index"][1][2]),
                             ("hand_thumb3", hand.THUMB_LENGTHS[2])):
            b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, body)
            pts.append(d.xpos[b] + d.xmat[b].reshape(3, 3) @ np.array([length, 0, 0]))
        return np.linalg.norm(pts[0] - pts[1]), (pts[0] + pts[1]) / 2

    gap, mid = tip_gap(hand.posture_vector("pinch"))
    assert gap < 0.02
    assert np.linalg.norm(mid - hand.GRASP_CONTACT["pinch"]) < 0.01
    assert tip_gap(hand.posture_vector("open"))[0] > 0.06


def test_shipped_textures_regenerate_exactly():
    """The PNGs under synth/assets are what the seeded generators draw (reproducible assets),
    and the wood's hue/saturation sit in the skin range."""
    from demograsp.synth import textures

    for name, gen in textures.GENERATORS.items():
        shipped = cv2.imread(str(textures.texture_path(name)), cv2.IMREAD_COLOR)
        assert shipped is not None, name
        assert np.array_equal(shipped, gen(textures.TEXTURE_SIZES[name])), name
    hsv = cv2.cvtColor(textures.load_texture("wood"), cv2.COLOR_BGR2HSV).reshape(-1, 3)
    assert 5 <= np.median(hsv[:, 0]) <= 20 and 60 <= np.median(hsv[:, 1]) <= 170
