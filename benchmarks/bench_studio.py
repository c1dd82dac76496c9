"""Benchmark of the demonstration studio (issue 2).

Prints:
  1. rendering speed: frames per second of `render_recording` at 320x240 and 640x480 (whole
     pipeline: plan, pose, two RGB + two segmentation renders, noise, MP4 writing, truth), and
     the wall time of a 10-demonstration 320x240 recording (issue 2: under 3 minutes);
  2. colour/texture overlap of the table and the hand (paper Fig. 4): Bhattacharyya
     coefficients of hue-only (16 bins), hue x saturation (8x8) and 8-neighbour LBP (256 codes)
     histograms of table pixels vs hand pixels (segmentation masks), per skin tone, and with
     the tracker's own features (`tracking.features.FeatureExtractor`) when that stage exists;
  3. an anchor: a fixed CPU workload timed in the same run, so numbers from a loaded machine
     can be compared (ratio = studio frame time / anchor time).

    python benchmarks/bench_studio.py [--quick] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402


def anchor_ms(repeats: int = 40) -> float:
    """A fixed workload: Gaussian blur + HSV conversion of a 640x480 image (median ms)."""
    img = np.random.default_rng(0).integers(0, 255, (480, 640, 3), dtype=np.uint8)
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        cv2.cvtColor(cv2.GaussianBlur(img, (0, 0), 3), cv2.COLOR_BGR2HSV)
        ts.append(time.perf_counter() - t)
    return 1000 * float(np.median(ts))


def render_speed(size, demos, seed, tmp) -> dict:
    from demograsp.recording import Recording
    from demograsp.synth.studio import render_recording

    out = Path(tmp) / f"rec_{size[0]}x{size[1]}_{demos}"
    t = time.perf_counter()
    render_recording(out, object="box", demos=demos, seed=seed, size=size, progress=False)
    wall = time.perf_counter() - t
    n = Recording.open(out).n_frames
    return {"size": f"{size[0]}x{size[1]}", "demos": demos, "frames": n, "wall_s": wall,
            "fps": n / wall, "ms_per_frame": 1000 * wall / n}


def lbp8(gray: np.ndarray) -> np.ndarray:
    """8-neighbour LBP code per pixel (neighbour >= centre), border = 0."""
    g = gray.astype(np.int16)
    c = g[1:-1, 1:-1]
    code = np.zeros_like(c, dtype=np.uint8)
    offs = [(-1, -1), (-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1)]
    H, W = g.shape
    for k, (dy, dx) in enumerate(offs):
        code |= ((g[1 + dy:H - 1 + dy, 1 + dx:W - 1 + dx] >= c).astype(np.uint8) << k)
    return np.pad(code, 1)


def bhattacharyya(a: np.ndarray, b: np.ndarray, bins: int) -> float:
    ha = np.bincount(a, minlength=bins).astype(float)
    hb = np.bincount(b, minlength=bins).astype(float)
    return float(np.sum(np.sqrt(ha / ha.sum() * hb / hb.sum())))


def overlap(size=(640, 480), frames_per_tone: int = 4, seed: int = 0) -> list[dict]:
    import mujoco

    from demograsp.synth import world as W
    from demograsp.synth.motion import plan_timeline
    from demograsp.synth.studio import SensorNoise, StudioRenderer, sample_appearance, \
        sample_placement

    try:                                  # the tracker's own features, when that stage exists
        from demograsp.tracking.features import FeatureExtractor
        extractors = {"trk_color": FeatureExtractor("color"),
                      "trk_texture": FeatureExtractor("color+texture")}
    except ImportError:
        extractors = {}
    rows = []
    rng = np.random.default_rng(seed)
    for tone in W.SKIN_TONES:
        poses = sample_placement(rng)
        look = sample_appearance(rng, tone, None)
        r = StudioRenderer(poses, W.StudioCameras(size=size), look)
        noise = SensorNoise((size[1], size[0], 3), 2.0, rng)
        table = mujoco.mj_name2id(r.model, mujoco.mjtObj.mjOBJ_GEOM, "table")
        tl = plan_timeline("box", poses["box"], 1, rng)
        rr = tl.reaches[0]
        times = np.linspace(rr.reach_start_s, rr.retreat_s, frames_per_tone)
        st = tl.evaluate(times)
        acc = {k: ([], []) for k in ("hue", "hs", "lbp", *extractors)}
        k3 = np.ones((3, 3), np.uint8)
        for i in range(len(times)):
            rgb, masks = r.render(st["pos"][i], st["rot"][i], st["posture"][i])
            img = noise(rgb[0])
            hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV).astype(int)
            code = lbp8(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)).astype(int)
            hand = cv2.erode(masks[0].astype(np.uint8), k3) > 0     # no border pixels
            tab = cv2.erode((r.last_seg[0] == table).astype(np.uint8), k3) > 0
            hue16 = hsv[..., 0] * 16 // 180
            hs = (hsv[..., 0] * 8 // 180) * 8 + hsv[..., 1] // 32
            feats = [("hue", hue16), ("hs", hs), ("lbp", code)]
            feats += [(k, fx.frame_bins(img).astype(int)) for k, fx in extractors.items()]
            for key, arr in feats:
                acc[key][0].append(arr[hand])
                acc[key][1].append(arr[tab])
        r.close()
        row = {"skin": tone}
        nb = [("hue", 16), ("hs", 64), ("lbp", 256)]
        nb += [(k, fx.n_bins) for k, fx in extractors.items()]
        for key, bins in nb:
            row[f"bc_{key}"] = bhattacharyya(np.concatenate(acc[key][0]),
                                             np.concatenate(acc[key][1]), bins)
        rows.append(row)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="1 demo per size, no 10-demo run")
    ap.add_argument("--json", default=None, help="write the results as JSON here")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    res: dict = {"anchor_ms_before": anchor_ms()}
    with tempfile.TemporaryDirectory() as tmp:
        speed = [render_speed((320, 240), 1 if args.quick else 3, args.seed, tmp),
                 render_speed((640, 480), 1 if args.quick else 3, args.seed, tmp)]
        if not args.quick:
            speed.append(render_speed((320, 240), 10, args.seed, tmp))
    res["anchor_ms_after"] = anchor_ms()
    anchor = 0.5 * (res["anchor_ms_before"] + res["anchor_ms_after"])
    res["speed"] = speed
    res["overlap"] = overlap(frames_per_tone=2 if args.quick else 4, seed=args.seed)

    print("Studio rendering speed (whole render_recording, MP4 out)")
    print(f"{'size':>8} {'demos':>5} {'frames':>6} {'wall s':>7} {'fps':>6} {'ms/frame':>8} "
          f"{'/anchor':>8}")
    for s in speed:
        print(f"{s['size']:>8} {s['demos']:>5} {s['frames']:>6} {s['wall_s']:7.1f} "
              f"{s['fps']:6.1f} {s['ms_per_frame']:8.1f} {s['ms_per_frame'] / anchor:8.1f}")
    print(f"anchor (blur+HSV 640x480): {res['anchor_ms_before']:.2f} ms before, "
          f"{res['anchor_ms_after']:.2f} ms after")
    print()
    print("Table vs hand histogram overlap (Bhattacharyya coefficient, 1 = identical)")
    trk = "bc_trk_color" in res["overlap"][0]
    print(f"{'skin':>8} {'hue16':>6} {'hue x sat':>9} {'LBP256':>7}"
          + (f" {'tracker colour':>14} {'tracker colour+LBP':>18}" if trk else ""))
    for o in res["overlap"]:
        print(f"{o['skin']:>8} {o['bc_hue']:6.3f} {o['bc_hs']:9.3f} {o['bc_lbp']:7.3f}"
              + (f" {o['bc_trk_color']:14.3f} {o['bc_trk_texture']:18.3f}" if trk else ""))
    if args.json:
        from demograsp.io import write_json

        write_json(args.json, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
