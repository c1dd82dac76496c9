"""Demonstration records from a stereo recording: real tracker, real SIFT, real eigen-hands.

The recordings here are built by the test itself (textured object planes, a skin-coloured hand
whose 2D shape depends on the grasp, moving along a known 3D path, spoken words from the
studio's bundled clips), so ground truth is exact and the test does not depend on the studio
renderer.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from demograsp.demonstrations import (extract_demonstrations, read_demonstrations,
                                      write_demonstrations)
from demograsp.geometry.camera import StereoCamera
from demograsp.geometry.transforms import apply_transform, invert_transform, look_at
from demograsp.io import read_csv
from demograsp.objects import ObjectDatabase, ObjectInfo
from demograsp.recording import Recording, RecordingWriter, Truth
from collections import namedtuple

Interval = namedtuple("Interval", "start_s stop_s start_score stop_score")

DATA = Path(__file__).parent / "data"
SIZE = (480, 360)
F_PX = 480.0
FPS = 25.0
SKIN = np.array([140, 170, 220], np.float32)


def _camera() -> tuple[StereoCamera, np.ndarray]:
    K = np.array([[F_PX, 0, SIZE[0] / 2], [0, F_PX, SIZE[1] / 2], [0, 0, 1]])
    cam = StereoCamera(K, np.zeros(5), K, np.zeros(5), np.eye(3), np.array([-0.1, 0, 0]), SIZE)
    return cam, look_at(np.array([0.0, 0.05, 0.40]), np.array([0.55, 0.0, 0.08]))


def _texture(rng) -> np.ndarray:
    noise = rng.uniform(0, 255, (20, 25, 3)).astype(np.uint8)
    noise[..., 2] //= 2                      # keep it away from skin hues
    return cv2.resize(noise, (300, 240), interpolation=cv2.INTER_CUBIC)


def _min_jerk(a, b, s):
    s = np.clip(s, 0, 1)
    return a + (b - a) * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)


def _hand_shape(img_mask: np.ndarray, c: np.ndarray, r: float, shape: str) -> None:
    """Draw a hand silhouette into a uint8 mask: 'fist' (a compact ellipse) or 'open'
    (palm and four spread fingers)."""
    cx, cy = int(round(c[0])), int(round(c[1]))
    if shape == "fist":
        cv2.ellipse(img_mask, (cx, cy), (int(r), int(0.72 * r)), 25, 0, 360, 255, -1)
    else:
        cv2.circle(img_mask, (cx, cy), int(0.62 * r), 255, -1)
        for k in range(4):
            ang = np.radians(-90 + (k - 1.5) * 24)
            tip = (int(cx + 1.45 * r * np.cos(ang)), int(cy + 1.45 * r * np.sin(ang)))
            cv2.line(img_mask, (cx, cy), tip, 255, max(2, int(0.26 * r)))


def make_demo_recording(out: Path, seed: int, plan=(("box", "cylindrical"),
                                                    ("noise", "lateral"))) -> dict:
    """Write a stereo recording of len(plan) demonstrations; returns its truth as dicts."""
    rng = np.random.default_rng(seed)
    cam, robot_T_left = _camera()
    left_T_robot = invert_transform(robot_T_left)
    textures = {"box": cv2.imread(str(DATA / "opencv_objects" / "box.png")),
                "noise": _texture(np.random.default_rng(99))}
    objects = {"box": np.array([0.50, 0.15 + rng.uniform(-0.02, 0.02), 0.08]),
               "noise": np.array([0.50, -0.15 + rng.uniform(-0.02, 0.02), 0.08])}
    bg = np.clip(np.linspace(95, 135, SIZE[0])[None, :, None]
                 + np.linspace(0, 20, SIZE[1])[:, None, None], 0, 255)
    bg = np.repeat(bg, 3, 2).astype(np.uint8)
    # static scene: the object planes, facing the camera, 0.18 m wide
    static = []
    for view in ("left", "right"):
        img = bg.copy()
        for name, c_robot in objects.items():
            tex = textures[name]
            h, w = tex.shape[:2]
            c = apply_transform(left_T_robot, c_robot)
            up = left_T_robot[:3, :3] @ np.array([0, 0, 1.0])
            u = np.cross(up, -c / np.linalg.norm(c))
            u /= np.linalg.norm(u)
            wm, hm = 0.18, 0.18 * h / w
            P = np.array([c - u * wm / 2 + up * hm / 2, c + u * wm / 2 + up * hm / 2,
                          c + u * wm / 2 - up * hm / 2, c - u * wm / 2 - up * hm / 2])
            uv = cam.project(P, view).astype(np.float32)
            H = cv2.getPerspectiveTransform(np.float32([[0, 0], [w, 0], [w, h], [0, h]]), uv)
            warped = cv2.warpPerspective(tex, H, SIZE)
            m = cv2.warpPerspective(np.full((h, w), 255, np.uint8), H, SIZE) > 128
            img[m] = warped[m]
        static.append(img)
    # timeline: per demo 0.2 s rest, 0.8 s reach, 0.7 s hold, 0.4 s return, 0.2 s rest
    rest = np.array([0.80, 0.0, 0.20])
    eye = robot_T_left[:3, 3]
    segs, events, demos = [], [], []
    t0 = 0.0
    for name, grasp in plan:
        toward = eye - objects[name]
        toward[2] = 0
        target = objects[name] + 0.06 * toward / np.linalg.norm(toward)
        reach_shape = "open" if grasp == "cylindrical" else "fist"
        hold_shape = "fist" if grasp == "cylindrical" else "open"
        segs.append((t0, t0 + 0.2, rest, rest, reach_shape))
        segs.append((t0 + 0.2, t0 + 1.0, rest, target, reach_shape))
        segs.append((t0 + 1.0, t0 + 1.7, target, target, hold_shape))
        segs.append((t0 + 1.7, t0 + 2.1, target, rest, reach_shape))
        segs.append((t0 + 2.1, t0 + 2.3, rest, rest, reach_shape))
        start_s, stop_s = t0 + 0.1, t0 + 1.6
        events += [(start_s, "start"), (stop_s, "stop")]
        demos.append((start_s, stop_s, name, grasp))
        t0 += 2.3
    n = int(round(t0 * FPS))
    r_px0 = rng.uniform(0.9, 1.1)
    truth_rows = {k: [] for k in ("frame", "t", "x", "y", "z", "lx", "ly", "rx", "ry",
                                  "visible_left", "visible_right")}
    writer = RecordingWriter(out, cam, FPS, robot_T_left, video="mp4")
    noise = [np.round(rng.normal(0, 1.5, (SIZE[1], SIZE[0], 3))).astype(np.int16)
             for _ in range(5)]
    for i in range(n):
        t = i / FPS
        a, b, pa, pb, shape = next(s for s in segs if s[0] <= t < s[1] + 1e-9)
        p = _min_jerk(pa, pb, (t - a) / (b - a))
        p_left = apply_transform(left_T_robot, p)
        frames = []
        uvs = []
        for k, view in enumerate(("left", "right")):
            uv = cam.project(p_left, view)[0]
            depth = p_left[2] if view == "left" else cam.left_to_right(p_left)[0, 2]
            r = r_px0 * F_PX * 0.035 / depth
            m = np.zeros(SIZE[::-1], np.uint8)
            _hand_shape(m, uv, r, shape)
            m = cv2.GaussianBlur(m, (3, 3), 0)
            ys, xs = np.nonzero(m)
            img = np.clip(static[k].astype(np.int16) + noise[(i + k) % len(noise)], 0,
                             255).astype(np.uint8)
            if len(xs):
                y0, y1, x0, x1 = ys.min(), ys.max() + 1, xs.min(), xs.max() + 1
                a = m[y0:y1, x0:x1, None].astype(np.float32) / 255
                img[y0:y1, x0:x1] = np.clip(img[y0:y1, x0:x1] * (1 - a) + SKIN * a, 0,
                                            255).astype(np.uint8)
            frames.append(img)
            uvs.append(uv)
        writer.add(*frames)
        for key, v in zip(truth_rows, (i, t, *p, *uvs[0], *uvs[1], 1, 1)):
            truth_rows[key].append(v)
    from demograsp.synth.audio import compose_speech_track

    audio, _ = compose_speech_track(n / FPS + 0.5, events, snr_db=30, rng=seed)
    writer.set_audio(audio, 16000)
    tr = Truth({k: np.array(v) for k, v in truth_rows.items()},
               {"start_s": np.array([d[0] for d in demos]),
                "stop_s": np.array([d[1] for d in demos]),
                "object": np.array([d[2] for d in demos]),
                "grasp_type": np.array([d[3] for d in demos])},
               {"object": np.array(list(objects)), "x": np.array([o[0] for o in objects.values()]),
                "y": np.array([o[1] for o in objects.values()]),
                "z": np.array([o[2] for o in objects.values()]),
                "yaw": np.zeros(len(objects))})
    writer.set_truth(tr)
    writer.close()
    return {"demos": demos, "objects": objects, "textures": textures}


@pytest.fixture(scope="module")
def studio(tmp_path_factory):
    """Two recordings (training seed, test seed), their hand tracks, an object database and a
    posture model trained on the training recording only."""
    from demograsp.posture.training import train_posture
    from demograsp.tracking.stereo import track_recording

    root = tmp_path_factory.mktemp("demos")
    train = make_demo_recording(root / "train", seed=1,
                                plan=(("box", "cylindrical"), ("noise", "lateral"),
                                      ("noise", "cylindrical"), ("box", "lateral")))
    test = make_demo_recording(root / "test", seed=2)
    db = ObjectDatabase(root / "db")
    for name, tex in train["textures"].items():
        p = root / f"{name}.png"
        cv2.imwrite(str(p), tex)
        db.add(name, [p], info=ObjectInfo(depth_m=0.0))
    model, samples = train_posture([root / "train"], n_components=10)
    track = track_recording(root / "test", progress=False)
    return {"root": root, "test": test, "db": db, "model": model, "samples": samples,
            "track": track}


def test_posture_training_samples(studio):
    s = studio["samples"]
    assert set(s.y) == {"cylindrical", "lateral"} and len(set(s.demo)) == 4
    # both views of ~0.6 s before each stop
    assert len(s) >= 4 * 2 * 10


def test_extract_with_known_intervals(studio, tmp_path):
    test = studio["test"]
    ivs = [Interval(a, b, 1.0, 1.0) for a, b, _, _ in test["demos"]]
    demos = extract_demonstrations(studio["root"] / "test", studio["db"], studio["model"],
                                   studio["track"], intervals=ivs)
    assert len(demos) == 2
    rec = Recording.open(studio["root"] / "test")
    truth = rec.truth()
    for d, (a, b, name, grasp) in zip(demos, test["demos"]):
        assert d.start_s == a and d.stop_s == b
        assert d.start_frame == round(a * FPS) and d.stop_frame == round(b * FPS)
        assert d.object == name
        assert np.linalg.norm([d.object_pose[k] - v for k, v in
                               zip("xyz", test["objects"][name])]) < 0.02
        assert d.grasp_type == grasp and d.grasp_confidence > 0.5
        assert d.barrett["fingers_rad"] == list(
            __import__("demograsp.posture", fromlist=["x"]).barrett_for(grasp).fingers_rad)
        # the trajectory follows the hand (blob centre vs truth palm: a few cm)
        sel = (truth.frames["t"] >= d.t[0] - 1e-6) & (truth.frames["t"] <= d.t[-1] + 1e-6)
        true_xyz = np.c_[truth.frames["x"], truth.frames["y"], truth.frames["z"]][sel]
        assert len(d.trajectory) >= 0.9 * sel.sum()
        assert np.median(np.linalg.norm(d.trajectory - true_xyz[:len(d.trajectory)],
                                        axis=1)) < 0.05


def test_written_files_roundtrip(studio, tmp_path):
    test = studio["test"]
    ivs = [Interval(a, b, 0.9, 0.8) for a, b, _, _ in test["demos"]]
    demos = extract_demonstrations(studio["root"] / "test", studio["db"], studio["model"],
                                   studio["track"], intervals=ivs)
    out = tmp_path / "demos.json"
    write_demonstrations(out, demos, ["a warning"], source="rec")
    data = json.loads(out.read_text())
    assert data["warnings"] == ["a warning"] and len(data["demonstrations"]) == 2
    for field in ("index", "start_s", "stop_s", "start_frame", "stop_frame", "object",
                  "object_pose", "grasp_type", "grasp_confidence", "barrett", "trajectory",
                  "t"):
        assert field in data["demonstrations"][0]
    back = read_demonstrations(out)
    for d, e in zip(demos, back):
        c = read_csv(tmp_path / f"demo_{d.index:02d}.csv", ("t", "x", "y", "z"))
        np.testing.assert_allclose(np.c_[c["x"], c["y"], c["z"]], d.trajectory, atol=1e-5)
        np.testing.assert_allclose(e.trajectory, d.trajectory)
        assert (e.object, e.grasp_type, e.stop_frame) == (d.object, d.grasp_type, d.stop_frame)


def test_unpairable_and_empty(studio):
    # no interval: no demonstration, and the reason is reported
    demos = extract_demonstrations(studio["root"] / "test", studio["db"], studio["model"],
                                   studio["track"], intervals=[])
    assert len(demos) == 0 and any("no start/stop" in w for w in demos.warnings)


def _speech_model_missing() -> bool:
    """The keyword model is the speech stage's package data; skip until it loads."""
    try:
        from demograsp.speech import default_model

        default_model()
        return False
    except Exception:  # noqa: BLE001 - any failure to load means: not built yet
        return True


@pytest.mark.slow
@pytest.mark.skipif(_speech_model_missing(), reason="speech keyword model not built yet")
def test_cli_end_to_end_with_speech(studio, tmp_path):
    """`demograsp demos` on the recording: speech, tracking, objects, posture."""
    from demograsp.cli import main

    model = tmp_path / "model.npz"
    studio["model"].save(model)
    out = tmp_path / "demos.json"
    rc = main(["demos", str(studio["root"] / "test"), "--objects", str(studio["db"].folder),
               "--posture", str(model), "--out", str(out), "--quiet"])
    assert rc == 0
    back = read_demonstrations(out)
    test = studio["test"]
    assert len(back) == len(test["demos"])
    for d, (a, b, name, grasp) in zip(back, test["demos"]):
        assert abs(d.start_s - a) < 0.2 and abs(d.stop_s - b) < 0.2
        assert d.object == name and d.grasp_type == grasp


def test_untracked_interval_is_reported(studio):
    import copy

    test = studio["test"]
    ivs = [Interval(a, b, 1.0, 1.0) for a, b, _, _ in test["demos"]]
    track = copy.copy(studio["track"])
    track.p_robot = track.p_robot.copy()
    a, b = round(ivs[0].start_s * FPS), round(ivs[0].stop_s * FPS)
    track.p_robot[a:b + 1] = np.nan
    demos = extract_demonstrations(studio["root"] / "test", studio["db"], studio["model"],
                                   track, intervals=ivs)
    assert len(demos) == 1 and demos[0].object == test["demos"][1][2]
    assert any("not tracked" in w for w in demos.warnings)
