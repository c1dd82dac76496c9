"""Pixel features of the hand tracker: HSV hue/saturation bins and 8-neighbour LBP codes.

Paper §IV-A and Fig. 3: the tracker's histogram has 8 bins per dimension over hue, saturation
(HSV) and an LBP texture code (Ojala et al.): each of the 8 neighbours is thresholded against the
centre (neighbour >= centre -> 1) and weighted 1, 2, 4, ... 128 clockwise from the top-left
neighbour. The 256 LBP codes are folded to 8 bins by a lookup table (`LBP_QUANTISERS`).

Everything here works on a region (a crop of the frame), never on the whole frame unless asked:
the tracker only computes features inside the bounding box it looks at.

Choices made by benchmarks/bench_tracking.py (studio recordings over wood, median centre error
of colour+texture against the hand-mask centroid):
- 256 -> 8 fold: `orient` (uniform codes binned by the direction of their edge, plus
  dark spot, flat, line end, non-uniform) is the default. With the tolerant codes below it
  beat `riu2` (rotation-invariant uniform, Ojala 2002, folded 10 -> 8) and `msb` (top 3 bits)
  on the studio: median error 1.3 / 1.2 / 2.2 px on the tan / light / medium-skin recordings
  against riu2's 5.6 / 1.8 / 1.9 and msb's 17.4 / 1.3 / 2.8 (bench_tracking.py, Dec 2026,
  segment centre; procedural wood 1.5 / riu2 1.3 / msb 2.6). Wood grain runs one way, so its
  edge codes pile into one direction bin; the hand's edges spread over all four.
- the tracker computes the Fig. 3 code on a lightly smoothed grey image (3x3 Gaussian,
  sigma 0.8) with a tolerance a = 3 (bit set when neighbour >= centre - a, the noise-robust
  form used for LBP background models / moving-object detection, Heikkilae & Pietikaeinen
  2006). Video compression leaves faint blocky noise on smooth skin that flips exact
  comparisons at random; with a = 3 smooth skin gives stable "flat" codes while wood grain
  keeps its edge codes. On the tan-skin recording (riu2) this cut the error from 17 to 5.5 px.
  `lbp_codes(gray)` with the defaults (tolerance 0) is exactly the paper's Fig. 3.
"""

from __future__ import annotations

import cv2
import numpy as np

from demograsp.errors import ConfigError

FEATURE_MODES = ("color", "color+texture")

# Fig. 3 neighbour order: top-left, top, top-right, right, bottom-right, bottom, bottom-left, left
# as (dy, dx); bit i has weight 2**i.
LBP_OFFSETS: tuple[tuple[int, int], ...] = (
    (-1, -1), (-1, 0), (-1, 1), (0, 1), (1, 1), (1, 0), (1, -1), (0, -1))


def lbp_codes(gray: np.ndarray, tolerance: int = 0, step: int = 1) -> np.ndarray:
    """8-neighbour LBP code (uint8) of every interior pixel of `gray` (H, W) -> (H-2, W-2).

    Pass a crop with a 1-pixel margin around the pixels you need codes for. `tolerance` a > 0
    sets a bit when neighbour >= centre - a (Heikkilae & Pietikaeinen's noise-robust LBP for
    moving-object detection, the paper's ref. [26]); a = 0 is exactly Fig. 3. `step` > 1
    gives the codes of every step-th interior pixel only (rows and columns 1, 1 + step, ...),
    still against their immediate neighbours: the same code, on a sparser grid.
    """
    g = np.asarray(gray)
    if g.ndim != 2 or g.shape[0] < 3 or g.shape[1] < 3:
        raise ValueError(f"lbp_codes needs a 2-D image of at least 3x3, got {g.shape}")
    h, w = g.shape
    if tolerance:
        g = g.astype(np.int16)
    st = max(int(step), 1)
    c = g[1:h - 1:st, 1:w - 1:st]
    if tolerance:
        c = c - np.int16(tolerance)
    code = np.zeros(c.shape, np.uint8)
    for bit, (dy, dx) in enumerate(LBP_OFFSETS):
        nb = g[1 + dy:h - 1 + dy:st, 1 + dx:w - 1 + dx:st]
        code |= (nb >= c).astype(np.uint8) << np.uint8(bit)
    return code


def lbp_code_of(neighbourhood: np.ndarray) -> int:
    """LBP code of the centre of one 3x3 neighbourhood (the paper's Fig. 3 worked example)."""
    return int(lbp_codes(np.asarray(neighbourhood).reshape(3, 3))[0, 0])


def _bits(code: int) -> list[int]:
    return [(code >> i) & 1 for i in range(8)]


def _transitions(code: int) -> int:
    b = _bits(code)
    return sum(b[i] != b[(i + 1) % 8] for i in range(8))


def _riu2_lut() -> np.ndarray:
    """Rotation-invariant uniform codes (Ojala 2002, LBP^riu2_8,1) folded from 10 to 8 bins.

    riu2 gives the number of set bits (0..8) for uniform patterns (<= 2 circular transitions:
    spots, flat areas, edges, corners, line ends) and 9 for all others. Folded to 8 bins as
    {0,1} dark spot / line end, 2, 3, 4, 5, 6 edge and corner curvatures, {7,8} bright spot or
    flat (camera-scale skin is mostly flat), 9 non-uniform (noise, grain crossings).
    """
    fold = {0: 0, 1: 0, 2: 1, 3: 2, 4: 3, 5: 4, 6: 5, 7: 6, 8: 6, 9: 7}
    lut = np.empty(256, np.uint8)
    for code in range(256):
        riu2 = sum(_bits(code)) if _transitions(code) <= 2 else 9
        lut[code] = fold[riu2]
    return lut


def _orient_lut() -> np.ndarray:
    """Uniform codes by orientation of their edge (4 directions) + spot/flat + non-uniform.

    Bins: 0 all-zero (dark spot), 1 all-one (flat/bright spot), 2..5 uniform patterns whose run
    of ones points (from the centre) in direction 0/45/90/135 deg mod 180 -- the edge normal,
    so an edge and its reverse share a bin --, 6 uniform patterns with 1 or 7 ones (line ends,
    spots), 7 non-uniform. Oriented wood grain falls into one or two of 2..5.
    """
    lut = np.empty(256, np.uint8)
    ang = np.array([np.arctan2(dy, dx) for dy, dx in LBP_OFFSETS])
    for code in range(256):
        b = np.array(_bits(code), float)
        n = int(b.sum())
        if code == 0:
            lut[code] = 0
        elif code == 255:
            lut[code] = 1
        elif _transitions(code) > 2:
            lut[code] = 7
        elif n in (1, 7):
            lut[code] = 6
        else:
            a = np.arctan2((b * np.sin(ang)).sum(), (b * np.cos(ang)).sum()) % np.pi
            # runs of odd length point at a neighbour (k * 45 deg), even ones half-way between
            # (k * 45 + 22.5): both fall into bin k
            lut[code] = 2 + int(np.floor((a + np.pi / 16) / (np.pi / 4))) % 4
    return lut


def _msb_lut() -> np.ndarray:
    """The three most significant bits (neighbours bottom-right, bottom, bottom-left, left): the
    naive 256 -> 8 fold, kept as the benchmark's baseline."""
    return (np.arange(256) >> 5).astype(np.uint8)


LBP_QUANTISERS: dict[str, np.ndarray] = {
    "riu2": _riu2_lut(),
    "orient": _orient_lut(),
    "msb": _msb_lut(),
}
DEFAULT_LBP_QUANTISER = "orient"


def hue_lut(bins: int = 8, offset: int = 0) -> np.ndarray:
    """OpenCV 8-bit hue (0..179) -> bin 0..bins-1; `offset` rotates the circle first."""
    h = (np.arange(256) + offset) % 180
    return np.minimum(h * bins // 180, bins - 1).astype(np.uint16)


def sat_lut(bins: int = 8) -> np.ndarray:
    """Saturation 0..255 -> bin 0..bins-1 (uniform)."""
    return (np.arange(256) * bins // 256).astype(np.uint16)


class FeatureExtractor:
    """Turns a frame region into joint histogram bin indices (uint16, values 0..M-1).

    `color`: hue x saturation (bins^2 = 64 bins); `color+texture`: hue x saturation x LBP
    (bins^3 = 512 bins), the paper's M. Bins are ordered (hue, sat, lbp), lbp fastest.
    """

    def __init__(self, features: str = "color+texture", bins: int = 8,
                 lbp_quantiser: str = DEFAULT_LBP_QUANTISER, hue_offset: int = 0,
                 lbp_smoothing: float = 0.0, lbp_tolerance: int = 0) -> None:
        if features not in FEATURE_MODES:
            raise ConfigError(f"features must be one of {FEATURE_MODES}, got {features!r}")
        if lbp_quantiser not in LBP_QUANTISERS:
            raise ConfigError(f"lbp_quantiser must be one of {sorted(LBP_QUANTISERS)}, "
                              f"got {lbp_quantiser!r}")
        if features == "color+texture" and bins != 8:
            raise ConfigError("color+texture uses 8 LBP bins: bins must be 8")
        self.features = features
        self.bins = int(bins)
        self.texture = features == "color+texture"
        self.n_bins = self.bins ** (3 if self.texture else 2)
        # hue and saturation folded into one 256x256 lookup: index = h*256 + s
        hb, sb = hue_lut(bins, hue_offset), sat_lut(bins)
        scale = self.bins if self.texture else 1
        self._hs_lut = ((hb[:, None] * self.bins + sb[None, :]) * scale).astype(np.uint16).ravel()
        self._lbp_lut = LBP_QUANTISERS[lbp_quantiser].astype(np.uint16)
        self.lbp_quantiser = lbp_quantiser
        self.lbp_smoothing = float(lbp_smoothing)
        self.lbp_tolerance = int(lbp_tolerance)

    def bin_image(self, frame_bgr: np.ndarray, box: tuple[int, int, int, int],
                  step: int = 1) -> np.ndarray:
        """Bin index of every pixel of `box` = (x0, y0, x1, y1) (clipped to the frame by the caller).

        LBP needs one pixel around the box; at the frame border the edge pixels are replicated.
        `step` > 1 samples every step-th pixel of the box (rows y0, y0 + step, ...; same for
        columns): a large target's histogram from a fraction of its pixels.
        """
        x0, y0, x1, y1 = box
        st = max(int(step), 1)
        hsv = cv2.cvtColor(subsample(frame_bgr, box, st), cv2.COLOR_BGR2HSV)
        idx = self._hs_lut[(hsv[..., 0].astype(np.intp) << 8) | hsv[..., 1]]
        if not self.texture:
            return idx
        H, W = frame_bgr.shape[:2]
        gx0, gy0, gx1, gy1 = max(x0 - 1, 0), max(y0 - 1, 0), min(x1 + 1, W), min(y1 + 1, H)
        gray = cv2.cvtColor(frame_bgr[gy0:gy1, gx0:gx1], cv2.COLOR_BGR2GRAY)
        pad = (y0 - gy0 == 0, y1 == gy1, x0 - gx0 == 0, x1 == gx1)
        if any(pad):
            gray = cv2.copyMakeBorder(gray, int(pad[0]), int(pad[1]), int(pad[2]), int(pad[3]),
                                      cv2.BORDER_REPLICATE)
        if self.lbp_smoothing > 0:
            gray = cv2.GaussianBlur(gray, (3, 3), self.lbp_smoothing)
        codes = lbp_codes(gray, self.lbp_tolerance, st)
        return idx + self._lbp_lut[codes]

    def frame_bins(self, frame_bgr: np.ndarray) -> np.ndarray:
        """Bin index of the whole frame (used only for re-acquisition and figures)."""
        H, W = frame_bgr.shape[:2]
        return self.bin_image(frame_bgr, (0, 0, W, H))


def subsample(image: np.ndarray, box: tuple[int, int, int, int], step: int = 1) -> np.ndarray:
    """image[y0:y1:step, x0:x1:step] as a contiguous array. For step > 1 OpenCV's nearest-
    neighbour resize picks exactly these pixels when the crop is a whole number of steps wide
    and high (source index = destination index x step), about twice as fast as numpy's strided
    copy of 3-byte pixels; near the image's right or bottom edge, where the crop cannot be
    extended to whole steps, numpy's copy is used."""
    x0, y0, x1, y1 = box
    st = max(int(step), 1)
    if st == 1:
        return image[y0:y1, x0:x1]
    nx, ny = -(-(x1 - x0) // st), -(-(y1 - y0) // st)
    ex, ey = x0 + nx * st, y0 + ny * st
    if ex <= image.shape[1] and ey <= image.shape[0]:
        return cv2.resize(image[y0:ey, x0:ex], (nx, ny), interpolation=cv2.INTER_NEAREST)
    return np.ascontiguousarray(image[y0:y1:st, x0:x1:st])


def histogram(bins: np.ndarray, weights: np.ndarray | None, n_bins: int) -> np.ndarray:
    """Normalised (sum 1) weighted histogram of bin indices; zeros if no weight."""
    h = np.bincount(bins.ravel(), None if weights is None else weights.ravel(),
                    minlength=n_bins).astype(np.float64)
    s = h.sum()
    return h / s if s > 0 else h


def bhattacharyya(p: np.ndarray, q: np.ndarray) -> float:
    """Bhattacharyya coefficient of two normalised histograms, 0 (disjoint) .. 1 (equal)."""
    return float(np.sqrt(p * q).sum())
