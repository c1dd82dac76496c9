"""Demonstration material for learning: real motion-capture reaches and studio-like reaches.

- `read_qualisys_tsv` reads a Qualisys TSV export (the DFKI hand-motion-capture test recording
  in tests/data/dfki_hand_mocap) into marker trajectories in metres.
- `segment_reaches` cuts a hand trajectory into reach-to-grasp segments by the hand-to-object
  distance: each reach runs from a distance maximum (hand withdrawn) to the next minimum (hand at
  the object).
- `minimum_jerk_reaches` makes human-like reaches (minimum-jerk profile, per-demonstration
  variation of start, via point and end, plus tracking noise) of the paper's three kinds —
  curved (book), descending (box), ascending (bottle) — for tests and benchmarks, until the
  studio's rendered demonstrations are used.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from demograsp.errors import DemograspError


def read_qualisys_tsv(path: str | Path) -> tuple[dict[str, np.ndarray], float]:
    """Marker trajectories {name: (n, 3) metres} and the frame rate of a Qualisys TSV export."""
    path = Path(path)
    if not path.is_file():
        raise DemograspError("motion-capture file not found", path)
    lines = path.read_text().splitlines()
    meta: dict[str, list[str]] = {}
    start = None
    for k, line in enumerate(lines[:40]):
        parts = line.rstrip("\t").split("\t")
        if parts[0] == "Frame":
            start = k
            break
        meta[parts[0]] = parts[1:]
    if start is None or "MARKER_NAMES" not in meta:
        raise DemograspError("not a Qualisys TSV export (no MARKER_NAMES / Frame header)", path)
    header = lines[start].rstrip("\t").split("\t")
    body = [ln.rstrip("\t").split("\t") for ln in lines[start + 1:] if ln.strip()]
    try:
        data = np.array([[float(v) if v else np.nan for v in row] for row in body])
    except ValueError as exc:
        raise DemograspError(f"non-numeric value in motion-capture data ({exc})", path) from None
    col = {name: j for j, name in enumerate(header)}
    fps = float(meta.get("FREQUENCY", ["100"])[0])
    markers = {}
    for name in meta["MARKER_NAMES"]:
        try:
            idx = [col[f"{name} X"], col[f"{name} Y"], col[f"{name} Z"]]
        except KeyError:
            raise DemograspError(f"marker {name!r} has no X/Y/Z columns", path) from None
        markers[name] = data[:, idx] / 1000.0          # the export is in millimetres
    return markers, fps


def segment_reaches(hand: np.ndarray, target: np.ndarray, fps: float, *,
                    smooth_s: float = 0.15, min_drop: float = 0.08,
                    min_duration_s: float = 0.4, plateau: float = 0.05
                    ) -> list[tuple[int, int]]:
    """(start, stop) frame ranges where the hand moves from far from `target` to near it.

    The hand-to-target distance is smoothed; a reach starts at a distance maximum and ends at
    the following minimum; reaches whose distance drops by less than `min_drop` metres or that
    last under `min_duration_s` are dropped; a reach starts where the distance has fallen by
    `plateau` of its drop (so a hand resting before it is not part of it).
    """
    from scipy.ndimage import uniform_filter1d
    from scipy.signal import find_peaks

    d = np.linalg.norm(np.asarray(hand, float) - np.asarray(target, float), axis=1)
    d = uniform_filter1d(d, max(int(round(smooth_s * fps)), 1), mode="nearest")
    dist_frames = max(int(round(min_duration_s * fps)), 1)
    # pad so that a recording starting (or ending) at an extreme still counts it as a peak
    lo, hi = float(d.min()), float(d.max())
    peaks, _ = find_peaks(np.concatenate([[lo], d, [lo]]), prominence=min_drop / 2,
                          distance=dist_frames)
    troughs, _ = find_peaks(-np.concatenate([[hi], d, [hi]]), prominence=min_drop / 2,
                            distance=dist_frames)
    peaks, troughs = peaks - 1, troughs - 1
    out = []
    for p in peaks:
        after = troughs[troughs > p]
        if not len(after):
            continue
        q = int(after[0])
        drop = d[p] - d[q]
        if drop >= min_drop and (q - p) >= dist_frames:
            # skip a resting plateau at the peak: start where the distance begins to fall
            start = p + int(np.flatnonzero(d[p:q] >= d[p] - plateau * drop)[-1])
            out.append((start, q + 1))
    return out


def mocap_reaches(path: str | Path, hand_marker: str = "hand_top",
                  object_marker: str = "pillow_top") -> tuple[list[np.ndarray], np.ndarray]:
    """The reach-to-grasp segments of a Qualisys recording: (list of (n_i, 3) m, grasp point)."""
    markers, fps = read_qualisys_tsv(path)
    for m in (hand_marker, object_marker):
        if m not in markers:
            raise DemograspError(f"marker {m!r} not in recording", path)
    hand, obj = markers[hand_marker], markers[object_marker]
    good = np.all(np.isfinite(hand), axis=1) & np.all(np.isfinite(obj), axis=1)
    if not good.all():
        idx = np.arange(len(hand))
        for arr in (hand, obj):
            for d in range(3):
                arr[:, d] = np.interp(idx, idx[good], arr[good, d])
    segs = segment_reaches(hand, obj, fps)
    return [hand[a:b].copy() for a, b in segs], np.median(obj, axis=0)


def minimum_jerk(n: int) -> np.ndarray:
    """Minimum-jerk progress s(tau) in [0, 1] at n evenly spaced times."""
    tau = np.linspace(0.0, 1.0, n)
    return 10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5


def minimum_jerk_reaches(kind: str = "curved", n_demos: int = 10, points: int = 160, *,
                         goal: tuple[float, float, float] | None = None,
                         start_spread: float = 0.03, via_spread: float = 0.025,
                         end_spread: float = 0.008, noise: float = 0.004,
                         seed: int | None = 0) -> list[np.ndarray]:
    """Studio-like reaches in the robot frame (x toward the demonstrator, z up, table z = 0).

    The hand starts near the demonstrator (x ~ 0.95) and reaches the object at `goal`; the path
    is a quadratic Bezier through a via point that makes it curved (lifted and sideways),
    descending (from above) or ascending (from low), timed by a minimum-jerk profile; each
    demonstration varies start, via and end points, and tracking noise is added.
    """
    rng = np.random.default_rng(seed)
    kinds = {
        # goal, start, via offset from the midpoint
        "curved": ((0.55, -0.14, 0.03), (0.95, -0.05, 0.10), (0.0, -0.12, 0.14)),
        "descending": ((0.55, 0.0, 0.09), (0.95, 0.05, 0.30), (0.0, 0.02, 0.06)),
        "ascending": ((0.55, 0.12, 0.11), (0.95, 0.02, 0.02), (0.0, 0.03, -0.01)),
    }
    if kind not in kinds:
        raise DemograspError(f"unknown reach kind {kind!r}; known: {', '.join(kinds)}")
    g0, s0, v_off = (np.array(v, float) for v in kinds[kind])
    if goal is not None:
        shift = np.asarray(goal, float) - g0
        g0, s0 = g0 + shift, s0 + shift
    demos = []
    for _ in range(n_demos):
        n = int(points + rng.integers(-points // 8, points // 8 + 1))
        s = s0 + rng.normal(0, start_spread, 3)
        g = g0 + rng.normal(0, end_spread, 3)
        v = 0.5 * (s + g) + v_off + rng.normal(0, via_spread, 3)
        u = minimum_jerk(n)[:, None]
        p = (1 - u) ** 2 * s + 2 * u * (1 - u) * v + u ** 2 * g
        # slow, smooth tracking noise plus jitter
        drift = np.cumsum(rng.normal(0, noise / 4, (n, 3)), axis=0)
        drift -= np.linspace(0, 1, n)[:, None] * drift[-1]
        demos.append(p + drift + rng.normal(0, noise / 4, (n, 3)))
    return demos
