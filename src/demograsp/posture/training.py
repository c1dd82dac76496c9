"""Training eigen-hands on studio recordings (their truth says each demonstration's grasp type).

Labelled samples are the tracked hand's patches in the frames just before each "stop" (the
hand holds its grasp there), in both views, from the recording's own hand track — the same
frames and the same tracker the demonstrations stage uses at run time, so training and use
see the same kind of weight images.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from demograsp.errors import RecordingError
from demograsp.posture.eigenhands import EigenHands

GRASP_WINDOW_S = 0.6


@dataclass
class PostureSamples:
    """Patches of one or more recordings: X (n, h, w) per input kind, labels, groups."""

    X: dict[str, np.ndarray]          # "weights" / "pixels" -> (n, h, w)
    y: np.ndarray                     # (n,) grasp type
    demo: np.ndarray                  # (n,) demonstration id (recording k, demo j) -> k*1000+j
    recording: np.ndarray             # (n,) recording index

    def __len__(self) -> int:
        return len(self.y)

    @staticmethod
    def concat(parts: Sequence["PostureSamples"]) -> "PostureSamples":
        keys = parts[0].X.keys()
        return PostureSamples({k: np.concatenate([p.X[k] for p in parts]) for k in keys},
                              np.concatenate([p.y for p in parts]),
                              np.concatenate([p.demo for p in parts]),
                              np.concatenate([p.recording for p in parts]))


def truth_track(rec, frames: Sequence[int], features: str = "color+texture"):
    """A `HandTrack` whose per-view states at `frames` are the tracker's step-2 weights for
    the studio's *true* hand ellipse (truth/frames.csv mask moments `l_mx, l_my, l_cov_*`,
    `r_*`): the EM tracker is started on that ellipse in that frame (its model from the skin
    pixels inside), so the weight image is the tracker's own, without tracking errors. Used
    to train and to measure the posture stage apart from the tracker."""
    from demograsp.tracking.emshift import EMShiftTracker
    from demograsp.tracking.offline import HandTrack

    from demograsp.demonstrations import POSTURE_RESEED, view_images

    F = rec.truth().frames
    for c in ("l_mx", "l_my", "l_cov_xx", "l_cov_xy", "l_cov_yy", "r_mx", "r_my"):
        if c not in F:
            raise RecordingError(f"truth/frames.csv lacks the mask moments ({c})", rec.path)
    n = rec.n_frames
    frames = sorted(set(int(f) for f in frames if 0 <= int(f) < n))
    images = view_images(rec, frames)
    states = {"l": [None] * n, "r": [None] * n}
    lost = {"l": np.ones(n, bool), "r": np.ones(n, bool)}
    for f in frames:
        for v, view in (("l", "left"), ("r", "right")):
            c = np.array([F[f"{v}_mx"][f], F[f"{v}_my"][f]], float)
            cov = np.array([[F[f"{v}_cov_xx"][f], F[f"{v}_cov_xy"][f]],
                            [F[f"{v}_cov_xy"][f], F[f"{v}_cov_yy"][f]]], float)
            if not (np.all(np.isfinite(c)) and np.all(np.isfinite(cov))) \
                    or np.linalg.det(cov) <= 1.0:
                continue
            try:
                states[v][f] = EMShiftTracker(features, **POSTURE_RESEED).start(
                    images[(view, f)], c, cov)
                lost[v][f] = False
            except ValueError:
                continue
    P = np.c_[F["x"], F["y"], F["z"]].astype(float)
    nan2 = np.full((n, 2), np.nan)
    return HandTrack(frame=np.arange(n), t=np.arange(n) / rec.fps, p_robot=P,
                     confidence=np.ones(n), lost_left=lost["l"], lost_right=lost["r"],
                     centers_left=nan2, centers_right=nan2.copy(),
                     states_left=states["l"], states_right=states["r"])


def jitter_track(track, frames: Sequence[int], rng: np.random.Generator,
                 shift: float = 0.3, scale_sd: float = 0.15, rot_deg: float = 10.0):
    """A copy of `track` whose states at `frames` have their ellipse moved (normal, `shift`
    major-axis sigmas per axis), scaled (log-normal, `scale_sd`) and turned (uniform
    +-`rot_deg`); the weight images stay."""
    import copy
    import dataclasses

    out = copy.copy(track)
    out.states_left = list(track.states_left)
    out.states_right = list(track.states_right)
    for states in (out.states_left, out.states_right):
        for f in frames:
            f = int(f)
            if f < 0 or f >= len(states) or states[f] is None:
                continue
            st = states[f]
            sig = float(np.sqrt(max(np.linalg.eigvalsh(st.cov)[-1], 1e-6)))
            a = np.radians(rng.uniform(-rot_deg, rot_deg))
            R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
            k = float(np.exp(rng.normal(0.0, scale_sd)))
            states[f] = dataclasses.replace(
                st, center=st.center + rng.normal(0.0, shift * sig, 2),
                cov=(k * k) * (R @ st.cov @ R.T))
    return out


def recording_samples(path: str | Path, inputs: Sequence[str] = ("weights",),
                      size: tuple[int, int] = (32, 32), scale: float = 1.5,
                      rotate: bool = True, window_s: float = GRASP_WINDOW_S, track=None,
                      views: Sequence[str] = ("left", "right"), index: int = 0,
                      progress: bool = False, ellipse: str = "track", augment: int = 0,
                      jitter: dict | None = None, seed: int = 0,
                      reseed: bool = False, model: EigenHands | None = None
                      ) -> PostureSamples:
    """Labelled patches of one studio recording (truth/demos.csv: stop_s, grasp_type).

    ellipse: "track" -- the hand tracker's states (`track`, tracked here when None);
    "truth" -- the tracker's weights for the true hand ellipse (`truth_track`).
    augment: add this many copies of every patch with the ellipse jittered (`jitter_track`,
    options in `jitter`), so that a model trained on true regions tolerates the tracker's
    offsets and size errors. model: take the patch settings (grow, norm) from this model.
    """
    from demograsp.demonstrations import (needs_images, posture_frames, track_patches,
                                          view_images)
    from demograsp.recording import Recording

    rec = Recording.open(path)
    if not rec.has_truth:
        raise RecordingError("training needs a studio recording with truth/demos.csv", path)
    truth = rec.truth()
    if ellipse not in ("track", "truth"):
        raise ValueError(f"ellipse must be 'track' or 'truth', not {ellipse!r}")
    if ellipse == "truth":
        fr = []
        for j in range(len(truth.demos["stop_s"])):
            f0 = int(round(float(truth.demos["start_s"][j]) * rec.fps))
            f1 = int(round(float(truth.demos["stop_s"][j]) * rec.fps))
            fr.extend(posture_frames(f1, f0, rec.fps, window_s))
        track = truth_track(rec, fr)
    elif track is None:
        from demograsp.tracking.offline import track_recording

        track = track_recording(rec.path, progress=progress)
    n = len(track)
    frames_per_demo = []
    for j in range(len(truth.demos["stop_s"])):
        f0 = int(np.clip(round(float(truth.demos["start_s"][j]) * rec.fps), 0, n - 1))
        f1 = int(np.clip(round(float(truth.demos["stop_s"][j]) * rec.fps), 0, n - 1))
        frames_per_demo.append(posture_frames(f1, f0, rec.fps, window_s))
    images = {}
    probe = [EigenHands(input=k, reseed=reseed) for k in inputs]
    if any(needs_images(m) for m in probe) and frames_per_demo:
        images = view_images(rec, np.concatenate(frames_per_demo))
    X: dict[str, list] = {k: [] for k in inputs}
    y, demo = [], []
    rng = np.random.default_rng([seed, index])
    for j, frames in enumerate(frames_per_demo):
        label = str(truth.demos["grasp_type"][j])
        copies = [track] + [jitter_track(track, frames, rng, **(jitter or {}))
                            for _ in range(int(augment))]
        for tk in copies:
            got = None
            for kind in inputs:
                m = EigenHands(input=kind, size=size, scale=scale, rotate=rotate,
                               reseed=reseed and ellipse == "track",
                               grow=model.grow if model is not None else 1.0,
                               norm=model.norm if model is not None else "ellipse")
                P, where = track_patches(m, tk, frames, views, images)
                if got is None:
                    got = len(P)
                elif len(P) != got:          # keep the kinds aligned: same frames for all
                    raise RuntimeError("weights and pixels patches differ in count")
                X[kind].append(P)
            y += [label] * (got or 0)
            demo += [index * 1000 + j] * (got or 0)
    h, w = size[1], size[0]

    def empty(kind):
        return np.zeros(((0, 2) if kind == "weights+pixels" else (0,)) + (h, w), np.float32)

    return PostureSamples({k: (np.concatenate(v) if v else empty(k)) for k, v in X.items()},
                          np.array(y, str), np.array(demo, int), np.full(len(y), index, int))


def train_posture(recordings: Sequence[str | Path], input: str = "weights",
                  progress: bool = False, ellipse: str = "track", augment: int = 0,
                  window_s: float | None = None, tracks: Sequence | None = None,
                  **params) -> tuple[EigenHands, PostureSamples]:
    """Fit `EigenHands(input=input, **params)` on the labelled frames of studio recordings
    (hand regions from the real tracker -- what the pipeline classifies --, or
    `ellipse="truth"`: from the studio's truth). `tracks`: already tracked `HandTrack`s, one
    per recording (tracked here when None)."""
    model = EigenHands(input=input, **params)
    parts = [recording_samples(p, (input,), model.size, model.scale, model.rotate, index=k,
                               progress=progress, ellipse=ellipse, augment=augment,
                               reseed=model.reseed, model=model,
                               window_s=GRASP_WINDOW_S if window_s is None else window_s,
                               track=None if tracks is None else tracks[k])
             for k, p in enumerate(recordings)]
    samples = PostureSamples.concat(parts)
    if len(np.unique(samples.y)) < 2:
        raise RecordingError(f"the recordings give {len(samples)} labelled frames of "
                             f"{len(np.unique(samples.y))} grasp type(s); training needs two "
                             f"or more", recordings[0])
    model.fit(samples.X[input], samples.y)
    return model, samples


def per_demo_accuracy(model: EigenHands, X: np.ndarray, y: np.ndarray, demo: np.ndarray
                      ) -> tuple[float, float]:
    """(per-frame accuracy, per-demonstration accuracy with `decide` over each demo's
    frames)."""
    if not len(y):
        return float("nan"), float("nan")
    frame_acc = float(np.mean(model.predict(X) == y))
    hits = []
    for d in np.unique(demo):
        sel = demo == d
        label, _ = model.decide(X[sel])
        hits.append(label == y[sel][0])
    return frame_acc, float(np.mean(hits))
