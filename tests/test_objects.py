"""SIFT object models: the real OpenCV pair, the database folder, 3D location from stereo."""

from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from demograsp.errors import ConfigError, DemograspError
from demograsp.geometry.camera import StereoCamera
from demograsp.geometry.transforms import apply_transform, invert_transform, look_at
from demograsp.objects import (ObjectDatabase, ObjectInfo, find_objects, locate_objects,
                               nearest_object)

DATA = Path(__file__).parent / "data"
BOX = DATA / "opencv_objects" / "box.png"
SCENE = DATA / "opencv_objects" / "box_in_scene.png"


@pytest.fixture()
def box_db(tmp_path):
    db = ObjectDatabase(tmp_path / "db")
    db.add("box", [BOX])
    return db


def test_real_box_found_in_real_scene(box_db):
    scene = cv2.imread(str(SCENE))
    dets = find_objects(scene, box_db)
    assert [d.name for d in dets] == ["box"]
    d = dets[0]
    assert d.inliers >= 40 and d.inliers <= d.matches
    # the inliers obey the homography; the outline is a convex quadrilateral inside the scene
    proj = cv2.perspectiveTransform(d.model_points.reshape(-1, 1, 2).astype(np.float64),
                                    d.homography).reshape(-1, 2)
    assert np.median(np.linalg.norm(proj - d.points, axis=1)) < 2.0
    h, w = scene.shape[:2]
    assert np.all((d.corners > -5) & (d.corners < [w + 5, h + 5]))


def test_box_not_found_where_it_is_not(box_db):
    for img in (DATA / "opencv_stereo_calib" / "left01.jpg", BOX):
        im = cv2.imread(str(img))
        if img == BOX:                         # a mirrored box is not the box
            im = cv2.flip(im, 1)
        assert find_objects(im, box_db) == []


def test_database_folder_cache_and_copy(box_db, tmp_path):
    folder = box_db.folder
    assert (folder / "box" / "box.png").is_file()
    assert (folder / "box" / "descriptors.npz").is_file()
    m1 = box_db.model("box")
    copy = tmp_path / "copied"
    shutil.copytree(folder, copy)
    db2 = ObjectDatabase.open(copy)
    assert db2.names == ["box"]
    m2 = db2.model("box")
    assert m2.n_keypoints == m1.n_keypoints > 100
    np.testing.assert_array_equal(np.concatenate(m2.descriptors), np.concatenate(m1.descriptors))
    # a second view invalidates the cache and adds its keypoints
    rot = cv2.rotate(cv2.imread(str(BOX)), cv2.ROTATE_90_CLOCKWISE)
    p = tmp_path / "box_rot.png"
    cv2.imwrite(str(p), rot)
    m3 = ObjectDatabase(copy).add("box", [p])
    assert len(m3.views) == 2 and m3.n_keypoints > m1.n_keypoints


def test_database_errors(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        ObjectDatabase.open(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(ConfigError, match="no objects"):
        ObjectDatabase.open(tmp_path / "empty")
    bad = tmp_path / "bad.png"
    bad.write_text("not an image")
    with pytest.raises(DemograspError, match="bad.png"):
        ObjectDatabase(tmp_path / "db").add("thing", [bad])


# ---------------------------------------------------------------- synthetic stereo scenes
def _camera(rng) -> StereoCamera:
    f = rng.uniform(500, 650)
    K = np.array([[f, 0, 320], [0, f, 240], [0, 0, 1.0]])
    return StereoCamera(K, np.zeros(5), K, np.zeros(5), np.eye(3),
                        np.array([-rng.uniform(0.08, 0.12), 0, 0]), (640, 480))


def _texture(rng, size=(220, 300)) -> np.ndarray:
    noise = rng.uniform(0, 255, (size[0] // 6, size[1] // 6, 3)).astype(np.uint8)
    return cv2.GaussianBlur(cv2.resize(noise, size[::-1], interpolation=cv2.INTER_CUBIC),
                            (3, 3), 0)


def _render(cam, planes, rng):
    """planes: list of (texture, centre_left (3,), u (3,), v (3,), width_m). Returns both
    views."""
    views = []
    bg = cv2.resize(rng.uniform(60, 200, (12, 16, 3)).astype(np.uint8), (640, 480))
    for view in ("left", "right"):
        img = bg.copy()
        for tex, c, u, v, wm in planes:
            h, w = tex.shape[:2]
            hm = wm * h / w
            P = np.array([c - u * wm / 2 - v * hm / 2, c + u * wm / 2 - v * hm / 2,
                          c + u * wm / 2 + v * hm / 2, c - u * wm / 2 + v * hm / 2])
            uv = cam.project(P, view).astype(np.float32)
            src = np.float32([[0, 0], [w, 0], [w, h], [0, h]])
            H = cv2.getPerspectiveTransform(src, uv)
            warped = cv2.warpPerspective(tex, H, (640, 480), flags=cv2.INTER_LINEAR)
            mask = cv2.warpPerspective(np.full((h, w), 255, np.uint8), H, (640, 480)) > 128
            img[mask] = warped[mask]
        views.append(img)
    return views


@pytest.mark.parametrize("seed", [1, 2])
def test_stereo_location_and_nearest(tmp_path, seed):
    rng = np.random.default_rng(seed)
    cam = _camera(rng)
    robot_T_left = look_at(np.array([-0.1, 0.05, 0.78]), np.array([0.6, 0.0, 0.05]))
    box_tex = cv2.imread(str(BOX))
    other_tex = _texture(rng)
    # two vertical planes facing the camera, in the robot frame
    left_T_robot = invert_transform(robot_T_left)
    planes, truth = [], {}
    for name, tex, xy in (("box", box_tex, (0.45, rng.uniform(0.12, 0.2))),
                          ("noise", other_tex, (0.45, -rng.uniform(0.12, 0.2)))):
        c_robot = np.array([xy[0], xy[1], 0.15])
        c_left = apply_transform(left_T_robot, c_robot)
        to_cam = -c_left / np.linalg.norm(c_left)
        up_left = left_T_robot[:3, :3] @ np.array([0, 0, 1.0])
        u = np.cross(up_left, to_cam)
        u /= np.linalg.norm(u)
        v = -up_left
        planes.append((tex, c_left, u, v, 0.22))
        truth[name] = c_robot
    left, right = _render(cam, planes, rng)
    db = ObjectDatabase(tmp_path / "db")
    for name, tex in (("box", box_tex), ("noise", other_tex)):
        p = tmp_path / f"{name}.png"
        cv2.imwrite(str(p), tex)
        db.add(name, [p], info=ObjectInfo(depth_m=0.0))
    locs = locate_objects(left, right, cam, robot_T_left, db)
    assert sorted(l.name for l in locs) == ["box", "noise"]
    for loc in locs:
        assert loc.n_points >= 10
        assert np.linalg.norm(loc.position - truth[loc.name]) < 0.01
    # the hand near one plane picks that object
    for name, c in truth.items():
        near, dist = nearest_object(locs, c + rng.normal(0, 0.02, 3))
        assert near.name == name and dist < 0.08


def test_depth_offset_pushes_back_along_view(tmp_path):
    rng = np.random.default_rng(7)
    cam = _camera(rng)
    tex = cv2.imread(str(BOX))
    # camera 0.1 m above the table looking horizontally along robot +x
    robot_T_left = look_at(np.array([0.0, 0.0, 0.1]), np.array([1.0, 0.0, 0.1]))
    c_left = np.array([0.0, 0.0, 0.6])
    left, right = _render(cam, [(tex, c_left, np.array([1.0, 0, 0]), np.array([0, 1.0, 0]),
                                 0.2)], rng)
    p = tmp_path / "box.png"
    cv2.imwrite(str(p), tex)
    for depth, z in ((0.0, None), (0.05, None), (0.05, 0.0)):
        db = ObjectDatabase(tmp_path / f"db{depth}{z}")
        db.add("box", [p], info=ObjectInfo(depth_m=depth, z_m=z))
        loc = locate_objects(left, right, cam, robot_T_left, db, upscale=1.0)[0]
        assert abs(loc.x - (0.6 + depth)) < 0.01 and abs(loc.y) < 0.01
        assert abs(loc.z - (0.1 if z is None else z)) < 0.01


def test_cli_add_find_list(tmp_path, capsys):
    import json

    from demograsp.cli import main

    db = tmp_path / "db"
    assert main(["objects", "add", "box", str(BOX), "--db", str(db)]) == 0
    assert main(["objects", "list", "--db", str(db)]) == 0
    out = tmp_path / "found.json"
    assert main(["objects", "find", str(SCENE), "--db", str(db), "--json", str(out)]) == 0
    found = json.loads(out.read_text())
    assert [f["object"] for f in found] == ["box"] and found[0]["inliers"] >= 40
    capsys.readouterr()
    assert main(["objects", "find", str(tmp_path / "none.png"), "--db", str(db)]) == 2
    assert "none.png" in capsys.readouterr().err
    assert main(["objects", "list", "--db", str(tmp_path / "nodb")]) == 2


# ---------------------------------------------------------------- studio recordings
STUDIO_VIEWS = dict(n_views=8, cylinder_views=24, elevation_deg=(35.0, 55.0),
                    distance_scale=(1.6, 1.9), resample=2.0)
DEMO = Path(__file__).resolve().parents[1] / "src" / "demograsp" / "data" / "demo"


@pytest.fixture(scope="module")
def studio_db(tmp_path_factory):
    """The studio's objects trained on head-camera-like rendered views (pipeline recipe)."""
    from demograsp.synth.objects_views import write_object_views

    root = tmp_path_factory.mktemp("studio_objects")
    write_object_views(root / "views", seed=0, **STUDIO_VIEWS)
    db = ObjectDatabase(root / "db")
    for d in sorted(p for p in (root / "views").iterdir() if p.is_dir()):
        db.add(d.name, sorted(d.glob("*.png")))
    return db


def test_object_views_parameters(tmp_path):
    from demograsp.synth.objects_views import write_object_views
    from demograsp.io import read_csv

    paths = write_object_views(tmp_path / "a", n_views=2, cylinder_views=5,
                               elevation_deg=(40, 45), objects=("bottle", "box"),
                               size=(160, 120))
    assert len(paths) == 7 and len(list((tmp_path / "a" / "bottle").glob("*.png"))) == 5
    v = read_csv(tmp_path / "a" / "bottle" / "views.csv", required=("elevation_deg",))
    assert np.all((v["elevation_deg"] >= 40) & (v["elevation_deg"] <= 45))
    # resample: the same view with less fine detail (as a half-resolution camera sees it)
    sharp = cv2.imread(str(paths[0]), cv2.IMREAD_GRAYSCALE).astype(float)
    soft_p = write_object_views(tmp_path / "b", n_views=2, cylinder_views=5,
                                elevation_deg=(40, 45), objects=("bottle",), size=(160, 120),
                                resample=2.0)[0]
    soft = cv2.imread(str(soft_p), cv2.IMREAD_GRAYSCALE).astype(float)
    assert soft.shape == sharp.shape
    lap = [np.abs(cv2.Laplacian(im, cv2.CV_64F)).mean() for im in (sharp, soft)]
    assert lap[1] < 0.8 * lap[0]


def _truth_xy(rec) -> dict[str, np.ndarray]:
    o = rec.truth().objects
    return {str(n): np.array([o["x"][i], o["y"][i]]) for i, n in enumerate(o["object"])}


def test_studio_recording_all_objects_located(studio_db):
    """Regression: the bottle (about 25x50 px at 320x240, a wrap-around label) used to be
    missed; all three objects must be found and located within 2 cm (x, y) of the truth."""
    from demograsp.objects import locate_in_recording, rest_frames
    from demograsp.recording import Recording

    rec = Recording.open(DEMO / "bottle")
    assert len(rest_frames(rec)) > 1 and rest_frames(rec)[0] == 0
    locs = locate_in_recording(rec, studio_db)
    truth = _truth_xy(rec)
    assert sorted(l.name for l in locs) == ["book", "bottle", "box"]
    for l in locs:
        assert np.hypot(l.x - truth[l.name][0], l.y - truth[l.name][1]) < 0.02, l.name


def test_studio_object_painted_out_is_not_found(studio_db):
    """No false detection: with the bottle painted out of both views (truth used only to
    make the test image), neither the bottle nor any object is reported where it stood."""
    from demograsp import scene
    from demograsp.recording import Recording

    rec = Recording.open(DEMO / "book")
    truth = _truth_xy(rec)
    L, R = rec.read_frames([0])
    c = truth["bottle"]
    ext = 0.06
    P = np.array([[c[0] + dx, c[1] + dy, z] for dx in (-ext, ext) for dy in (-ext, ext)
                  for z in (0.0, scene.object_spec("bottle").height + 0.02)])
    lTr = invert_transform(rec.robot_T_left)
    imgs = []
    for view, im in (("left", L[0]), ("right", R[0])):
        uv = rec.camera.project(apply_transform(lTr, P), view)
        m = np.zeros(im.shape[:2], np.uint8)
        cv2.fillConvexPoly(m, cv2.convexHull(uv.astype(np.int32)), 255)
        imgs.append(cv2.inpaint(im, m, 5, cv2.INPAINT_TELEA))
    locs = locate_objects(imgs[0], imgs[1], rec.camera, rec.robot_T_left, studio_db)
    assert "book" in [l.name for l in locs]
    for l in locs:
        assert l.name != "bottle"
        assert np.hypot(l.x - c[0], l.y - c[1]) > 0.05
