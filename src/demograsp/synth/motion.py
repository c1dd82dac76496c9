"""Human-like reaching: minimum-jerk paths through a via point, tremor, and the timeline of a
recording (spoken "start", reach, grasp, pause, "stop", retreat, distractor words).

Why minimum jerk: human point-to-point arm movements are smooth with a bell-shaped speed
profile (Flash & Hogan 1985); a via point gives the paper's approach styles (section V: curved
for the book, descending onto the box, ascending to the bottle). The path is the discrete
minimiser of the summed squared third difference with fixed start, via and end points and zero
end velocity/acceleration (a small KKT solve), sampled finely and interpolated at frame times.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from demograsp import scene
from demograsp.synth import hand as hand_model

N_PATH = 160            # samples of a normalised path


def minimum_jerk(p0: np.ndarray, p1: np.ndarray, via: np.ndarray | None = None,
                 via_frac: float = 0.5, n: int = N_PATH) -> np.ndarray:
    """(n, 3) positions at normalised times linspace(0, 1, n): the minimum-jerk path from p0 to
    p1 (zero velocity and acceleration at both ends), through `via` at `via_frac` if given."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    D = np.diff(np.eye(n), 3, axis=0)                   # (n-3, n) third differences
    H = D.T @ D
    rows, rhs = [], []
    for k, p in ((0, p0), (1, p0), (2, p0), (n - 1, p1), (n - 2, p1), (n - 3, p1)):
        rows.append(k)
        rhs.append(p)
    if via is not None:
        rows.append(int(round(np.clip(via_frac, 0.1, 0.9) * (n - 1))))
        rhs.append(np.asarray(via, float))
    A = np.zeros((len(rows), n))
    A[np.arange(len(rows)), rows] = 1.0
    K = np.block([[H, A.T], [A, np.zeros((len(rows), len(rows)))]])
    b = np.vstack([np.zeros((n, 3)), np.asarray(rhs)])
    return np.linalg.solve(K, b)[:n]


def min_jerk_profile(tau: np.ndarray) -> np.ndarray:
    """The 1-D minimum-jerk time profile 10t^3 - 15t^4 + 6t^5 on [0, 1] (clipped)."""
    t = np.clip(tau, 0.0, 1.0)
    return t ** 3 * (10 - 15 * t + 6 * t ** 2)


def _smoothstep(a: float, b: float, x: np.ndarray) -> np.ndarray:
    return min_jerk_profile((np.asarray(x, float) - a) / (b - a))


def hand_frame(normal: np.ndarray, fingers: np.ndarray) -> np.ndarray:
    """Hand axes as columns (x fingers, y, z palm normal) from a palm normal and an
    approximate finger direction (orthogonalised)."""
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n)
    f = np.asarray(fingers, float)
    f = f - n * (f @ n)
    f /= np.linalg.norm(f)
    return np.stack([f, np.cross(n, f), n], axis=1)


# palm normal and finger direction at the grasp, robot frame (the demonstrator faces -x and
# reaches with the right hand, which comes from +y)
GRASP_ORIENTATION: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "cylindrical": ((-0.35, -0.94, 0.0), (-0.94, 0.35, 0.05)),
    "spherical": ((0.0, 0.0, -1.0), (-0.95, -0.30, 0.0)),
    "pinch": ((-0.45, -0.25, -0.86), (-0.85, -0.25, 0.45)),
    "lateral": ((-0.25, 0.0, -0.97), (-0.95, -0.25, 0.25)),
}
REST_ORIENTATION = ((0.05, -0.1, -1.0), (-0.9, -0.45, 0.0))
# lowest palm-centre height per grasp type, so that a hand held sideways (cylindrical) does not
# sink into the table when the object is flat (a book)
MIN_PALM_Z: dict[str, float] = {"cylindrical": 0.05, "spherical": 0.03, "pinch": 0.03,
                                "lateral": 0.02}


def surface_exit(name: str, pose: tuple[float, float, float, float], p: np.ndarray,
                 direction: np.ndarray) -> np.ndarray:
    """Where the ray from `p` (inside or on the object) along `direction` leaves the object's
    shape (robot frame): the palm touches the surface there."""
    spec = scene.object_spec(name)
    x, y, z, yaw = pose
    c, s = np.cos(yaw), np.sin(yaw)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
    q = R.T @ (np.asarray(p, float) - [x, y, z])
    d = R.T @ (np.asarray(direction, float) / np.linalg.norm(direction))
    if spec.shape == "cylinder":
        r, h = spec.size
        a, b = d[0] ** 2 + d[1] ** 2, 2 * (q[0] * d[0] + q[1] * d[1])
        cc = q[0] ** 2 + q[1] ** 2 - r ** 2
        t_side = (-b + np.sqrt(max(b * b - 4 * a * cc, 0))) / (2 * a) if a > 1e-12 else np.inf
        t_cap = ((h - q[2]) / d[2] if d[2] > 1e-12 else (-q[2] / d[2] if d[2] < -1e-12
                                                         else np.inf))
        t = max(0.0, min(t_side, t_cap))
    else:
        half = np.asarray(spec.size) / 2
        lo, hi = np.array([-half[0], -half[1], 0.0]), np.array([half[0], half[1], 2 * half[2]])
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (lo - q) / d, (hi - q) / d
        tmax = np.where(np.abs(d) > 1e-12, np.maximum(t1, t2), np.inf)
        t = max(0.0, float(tmax.min()))
    return np.asarray(p, float) + np.asarray(direction, float) / np.linalg.norm(direction) * t


@dataclass
class Reach:
    """One demonstration's movement, in recording time (s)."""

    index: int
    grasp_type: str
    approach: str
    start_word_s: float            # planned onset of "start"
    reach_start_s: float
    grasp_s: float                 # hand arrives (end of the reach)
    stop_word_s: float             # planned onset of "stop"
    retreat_s: float               # pause ends, retreat begins
    end_s: float                   # back at rest
    reach_path: np.ndarray         # (N_PATH, 3)
    retreat_path: np.ndarray       # (N_PATH, 3)
    R_rest0: np.ndarray
    R_grasp: np.ndarray
    R_rest1: np.ndarray
    grasp_point: np.ndarray        # palm centre at the grasp (robot frame)


@dataclass
class Timeline:
    """A whole recording's plan: reaches, word events and the rest poses between."""

    duration_s: float
    reaches: list[Reach]
    words: list[tuple[float, str]]             # (onset_s, word): start/stop and distractors
    rest_points: list[np.ndarray]              # rest pose before reach i (and after the last)
    rest_R: list[np.ndarray]
    tremor: dict = field(default_factory=dict)

    def evaluate(self, t: np.ndarray) -> dict[str, np.ndarray]:
        """Per time: palm position (N, 3), hand axes (N, 3, 3), posture (N, J), aperture (N,),
        demo index (N,) (-1 outside), phase (N,) strings."""
        t = np.asarray(t, float)
        n = len(t)
        pos = np.empty((n, 3))
        rot = np.empty((n, 3, 3))
        aperture = np.zeros(n)
        demo = np.full(n, -1)
        phase = np.full(n, "rest", dtype=object)
        gtype = np.full(n, "none", dtype=object)
        posture = np.tile(hand_model.posture_vector("open"), (n, 1))
        # rest everywhere first (between reaches: the rest point that follows)
        edges = [r.reach_start_s for r in self.reaches]
        k = np.searchsorted(edges, t, side="right")          # reaches started before t
        for i in range(len(self.rest_points)):
            m = k == i
            pos[m] = self.rest_points[i]
            rot[m] = self.rest_R[i]
        for r in self.reaches:
            # demo span: from the spoken "start" to the end of the retreat
            demo[(t >= r.start_word_s) & (t < r.end_s)] = r.index
            gtype[(t >= r.start_word_s) & (t < r.end_s)] = r.grasp_type
            m = (t >= r.reach_start_s) & (t < r.grasp_s)
            tau = (t[m] - r.reach_start_s) / (r.grasp_s - r.reach_start_s)
            pos[m] = _interp_path(r.reach_path, tau)
            rot[m] = _slerp(r.R_rest0, r.R_grasp, min_jerk_profile(tau))
            a = 0.5 * _smoothstep(0.05, 0.55, tau) + 0.5 * _smoothstep(0.78, 1.0, tau)
            aperture[m] = a
            phase[m] = "reach"
            m = (t >= r.grasp_s) & (t < r.retreat_s)
            pos[m] = r.grasp_point
            rot[m] = r.R_grasp
            aperture[m] = 1.0
            phase[m] = "grasp"
            m = (t >= r.retreat_s) & (t < r.end_s)
            tau = (t[m] - r.retreat_s) / (r.end_s - r.retreat_s)
            pos[m] = _interp_path(r.retreat_path, tau)
            rot[m] = _slerp(r.R_grasp, r.R_rest1, min_jerk_profile(tau))
            aperture[m] = 1.0 - _smoothstep(0.0, 0.4, tau)
            phase[m] = "retreat"
            m = (t >= r.reach_start_s) & (t < r.end_s)
            posture[m] = hand_model.preshape(r.grasp_type, aperture[m])
        pos = pos + self._tremor(t)
        return {"pos": pos, "rot": rot, "posture": posture, "aperture": aperture,
                "demo": demo, "phase": phase, "grasp_type": gtype}

    def _tremor(self, t: np.ndarray) -> np.ndarray:
        """Physiological tremor (8-12 Hz, about a millimetre) plus slow postural drift."""
        tr = self.tremor
        if not tr:
            return np.zeros((len(t), 3))
        out = np.zeros((len(t), 3))
        for f, a, ph in zip(tr["freq"], tr["amp"], tr["phase"]):
            out += a * np.sin(2 * np.pi * f * t[:, None] + ph)
        return out


def _interp_path(path: np.ndarray, tau: np.ndarray) -> np.ndarray:
    s = np.linspace(0, 1, len(path))
    return np.stack([np.interp(tau, s, path[:, k]) for k in range(3)], axis=1)


def _slerp(R0: np.ndarray, R1: np.ndarray, s: np.ndarray) -> np.ndarray:
    if not len(s):
        return np.zeros((0, 3, 3))
    sl = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([R0, R1])))
    return sl(np.clip(s, 0, 1)).as_matrix()


def _jitter_rotation(R: np.ndarray, rng: np.random.Generator, deg: float) -> np.ndarray:
    return Rotation.from_rotvec(rng.normal(0, np.radians(deg), 3)).as_matrix() @ R


def grasp_target(obj: str, pose: tuple[float, float, float, float], grasp_type: str,
                 R_grasp: np.ndarray) -> np.ndarray:
    """Palm centre at the grasp: the object's grasp point (x, y, grasp_height) pushed out along
    the palm normal to the object's surface, minus the grasp type's contact offset."""
    spec = scene.object_spec(obj)
    x, y, z, _ = pose
    p = np.array([x, y, z + spec.grasp_height])
    contact = surface_exit(obj, pose, p, -R_grasp[:, 2]) - 0.002 * R_grasp[:, 2]
    palm = contact - R_grasp @ hand_model.GRASP_CONTACT[grasp_type]
    palm[2] = max(palm[2], z + MIN_PALM_Z[grasp_type])
    return palm


def _via_point(approach: str, p0: np.ndarray, p1: np.ndarray, rng: np.random.Generator
               ) -> tuple[np.ndarray, float]:
    d = p1 - p0
    horiz = np.array([d[0], d[1], 0.0])
    horiz /= np.linalg.norm(horiz) + 1e-9
    side = np.array([-horiz[1], horiz[0], 0.0])
    lateral = side * rng.uniform(-0.035, 0.035)            # approach direction variation
    if approach == "descending":                            # above the object, then down
        via = p1 - horiz * rng.uniform(0.06, 0.11)
        via[2] = p1[2] + rng.uniform(0.12, 0.18)
        frac = rng.uniform(0.55, 0.68)
    elif approach == "ascending":                           # low over the table, then up
        via = p0 + d * rng.uniform(0.5, 0.62)
        via[2] = max(min(p0[2], p1[2]) - rng.uniform(0.0, 0.02), 0.045)
        frac = rng.uniform(0.5, 0.62)
    else:                                                   # curved: a high arc
        via = p0 + d * rng.uniform(0.42, 0.55)
        via[2] = max(p0[2], p1[2]) + rng.uniform(0.13, 0.19)
        frac = rng.uniform(0.42, 0.55)
    return via + lateral, frac


def rest_point(rng: np.random.Generator) -> np.ndarray:
    """Where the hand rests between demonstrations: on the table near the demonstrator."""
    return np.array([rng.uniform(0.86, 0.92), rng.uniform(0.14, 0.24), rng.uniform(0.05, 0.07)])


def plan_timeline(obj: str, pose: tuple[float, float, float, float], n_demos: int,
                  rng: np.random.Generator, grasp_type: str | None = None,
                  distractors: list[str] | None = None,
                  word_len_s: float | dict[str, float] = 0.95,
                  approach: str | None = None) -> Timeline:
    """Plan a recording: per demonstration "start" -> reach (0.8-2 s, minimum jerk through the
    approach's via point) -> grasp -> pause -> "stop" (during or just after the pause) ->
    retreat; distractor words between demonstrations. `word_len_s`: the longest a spoken word
    lasts (one number, or per word), so the reach starts only after "start" has ended and no
    two words overlap."""
    lens = word_len_s if isinstance(word_len_s, dict) else {}
    default_len = 0.95 if isinstance(word_len_s, dict) else float(word_len_s)

    def wlen(word: str) -> float:
        return float(lens.get(word, default_len))

    spec = scene.object_spec(obj)
    gt = grasp_type or spec.grasp_type
    style = approach or spec.approach
    t = rng.uniform(0.6, 1.0)
    words: list[tuple[float, str]] = []
    reaches: list[Reach] = []
    rest_pts = [rest_point(rng)]
    rest_R = [_jitter_rotation(hand_frame(*REST_ORIENTATION), rng, 5)]
    if distractors and rng.random() < 0.5:
        word = str(rng.choice(distractors))
        words.append((t, word))
        t += wlen(word) + rng.uniform(0.5, 0.9)
    base_R = hand_frame(*GRASP_ORIENTATION[gt])
    for i in range(n_demos):
        start_word = t
        reach_start = start_word + wlen("start") + rng.uniform(0.1, 0.4)
        dur = rng.uniform(0.8, 2.0)
        grasp = reach_start + dur
        pause = rng.uniform(0.8, 1.4)
        stop_word = grasp + rng.uniform(0.25, pause)
        retreat = grasp + pause
        back = rng.uniform(0.8, 1.4)
        end = retreat + back
        R_g = _jitter_rotation(base_R, rng, 6)
        p_g = grasp_target(obj, pose, gt, R_g)
        p0 = rest_pts[-1]
        via, frac = _via_point(style, p0, p_g, rng)
        path = minimum_jerk(p0, p_g, via, frac)
        p_next = rest_point(rng)
        lift = p_g + np.array([rng.uniform(0.05, 0.09), 0.0, rng.uniform(0.05, 0.09)])
        ret = minimum_jerk(p_g, p_next, lift, rng.uniform(0.3, 0.45))
        R_next = _jitter_rotation(hand_frame(*REST_ORIENTATION), rng, 5)
        reaches.append(Reach(i, gt, style, start_word, reach_start, grasp, stop_word, retreat,
                             end, path, ret, rest_R[-1], R_g, R_next, p_g))
        words += [(start_word, "start"), (stop_word, "stop")]
        rest_pts.append(p_next)
        rest_R.append(R_next)
        t = max(end, stop_word + wlen("stop")) + rng.uniform(0.4, 0.8)
        if distractors and i < n_demos - 1 and rng.random() < 0.85:
            word = str(rng.choice(distractors))
            words.append((t, word))
            t += wlen(word) + rng.uniform(0.5, 0.9)
        elif i < n_demos - 1:
            t += rng.uniform(0.3, 0.8)
    duration = t + rng.uniform(0.3, 0.6)
    tremor = {"freq": rng.uniform(8, 12, 2).tolist() + rng.uniform(0.2, 0.6, 2).tolist(),
              "amp": [rng.uniform(0.0004, 0.0009, 3) for _ in range(2)]
              + [rng.uniform(0.001, 0.003, 3) for _ in range(2)],
              "phase": [rng.uniform(0, 2 * np.pi, 3) for _ in range(4)]}
    return Timeline(duration, reaches, sorted(words), rest_pts, rest_R, tremor)
