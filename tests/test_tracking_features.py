"""Features of the hand tracker: the paper's Fig. 3 LBP example, vectorised codes, bins."""

import cv2
import numpy as np
import pytest

from demograsp.errors import ConfigError
from demograsp.tracking.features import (LBP_OFFSETS, LBP_QUANTISERS, FeatureExtractor,
                                         bhattacharyya, histogram, lbp_code_of, lbp_codes)


def test_lbp_fig3_example():
    # Fig. 3: neighbourhood 4 8 4 / 8 6 5 / 5 2 9 -> threshold 0 1 0 / 1 . 0 / 0 0 1
    nb = np.array([[4, 8, 4], [8, 6, 5], [5, 2, 9]], np.uint8)
    code = lbp_code_of(nb)
    assert code == 146 == 2 + 16 + 128
    pattern = "".join(str((code >> i) & 1) for i in range(8))  # clockwise from top-left
    assert pattern == "01001001"


def _naive_lbp(g: np.ndarray) -> np.ndarray:
    out = np.zeros((g.shape[0] - 2, g.shape[1] - 2), np.uint8)
    for y in range(1, g.shape[0] - 1):
        for x in range(1, g.shape[1] - 1):
            c = 0
            for bit, (dy, dx) in enumerate(LBP_OFFSETS):
                c |= int(g[y + dy, x + dx] >= g[y, x]) << bit
            out[y - 1, x - 1] = c
    return out


def test_lbp_vectorised_matches_naive():
    rng = np.random.default_rng()
    g = rng.integers(0, 256, (17, 23), dtype=np.uint8)
    g[3:6, 3:6] = 77  # ties: neighbour == centre counts as 1
    assert np.array_equal(lbp_codes(g), _naive_lbp(g))


@pytest.mark.parametrize("name", sorted(LBP_QUANTISERS))
def test_quantisers_map_256_codes_to_8_bins(name):
    lut = LBP_QUANTISERS[name]
    assert lut.shape == (256,) and lut.min() == 0 and lut.max() == 7


def test_riu2_is_rotation_invariant():
    lut = LBP_QUANTISERS["riu2"]
    for code in np.random.default_rng().integers(0, 256, 50):
        code = int(code)
        rot = ((code << 1) | (code >> 7)) & 0xFF
        assert lut[code] == lut[rot]
    assert lut[0] == 0 and lut[255] == 6 and lut[0b01010101] == 7  # spot, flat, non-uniform


def test_bins_in_range_and_roi_matches_full_frame():
    rng = np.random.default_rng()
    img = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
    for feats, m in (("color", 64), ("color+texture", 512)):
        fx = FeatureExtractor(feats)
        assert fx.n_bins == m
        full = fx.frame_bins(img)
        assert full.min() >= 0 and full.max() < m
        roi = fx.bin_image(img, (10, 5, 50, 40))
        assert np.array_equal(roi, full[5:40, 10:50])


def test_colour_bins_follow_hsv():
    img = np.zeros((4, 4, 3), np.uint8)
    img[:] = (122, 159, 215)  # BGR of hue 12, saturation 110
    hsv = cv2.cvtColor(img, cv2.COLOR_BGR2HSV)[0, 0]
    b = FeatureExtractor("color").frame_bins(img)
    assert np.all(b == (hsv[0] * 8 // 180) * 8 + hsv[1] // 32)


def test_histogram_and_bhattacharyya():
    rng = np.random.default_rng()
    b = rng.integers(0, 64, 1000)
    h = histogram(b, rng.random(1000), 64)
    assert h.sum() == pytest.approx(1.0)
    assert bhattacharyya(h, h) == pytest.approx(1.0)
    assert bhattacharyya(h, np.roll(np.eye(64)[0], 0)) < 1.0


def test_bad_feature_name():
    with pytest.raises(ConfigError):
        FeatureExtractor("texture")


def test_lbp_tolerance_makes_noisy_flat_regions_stable():
    rng = np.random.default_rng()
    flat = np.clip(120 + rng.integers(-1, 2, (30, 30)), 0, 255).astype(np.uint8)
    exact = lbp_codes(flat)
    tolerant = lbp_codes(flat, tolerance=3)
    assert len(np.unique(exact)) > 20          # noise decides the exact code
    assert np.all(tolerant == 255)             # with a = 3 a flat patch is one code
    edge = np.zeros((5, 5), np.uint8)
    edge[:, 3:] = 200                          # a vertical step still gives an edge code
    assert lbp_codes(edge, tolerance=3)[1, 1] == lbp_codes(edge)[1, 1]


def test_strided_bins_sample_the_full_resolution_bins():
    # step > 1 (large, near hands) must give exactly the full-resolution codes on its grid
    rng = np.random.default_rng(int(np.random.SeedSequence().entropy % 2**32))
    img = rng.integers(0, 256, (97, 131, 3), dtype=np.uint8)
    img = cv2.GaussianBlur(img, (5, 5), 1.0)
    g = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    for step in (2, 3):
        assert np.array_equal(lbp_codes(g, 3, step), lbp_codes(g, 3)[::step, ::step])
        fx = FeatureExtractor("color+texture", lbp_smoothing=0.8, lbp_tolerance=3)
        box = (int(rng.integers(0, 20)), int(rng.integers(0, 20)), 120, 90)
        full = fx.bin_image(img, box)
        assert np.array_equal(fx.bin_image(img, box, step), full[::step, ::step])


def test_subsample_picks_the_strided_pixels():
    # OpenCV's nearest resize where the crop is whole steps, numpy's copy at the edges: both
    # must equal image[y0:y1:step, x0:x1:step] for any box, step and channel count
    from demograsp.tracking.features import subsample
    seed = int(np.random.SeedSequence().entropy % 2**32)
    rng = np.random.default_rng(seed)
    for _ in range(400):
        H, W = (int(v) for v in rng.integers(3, 70, 2))
        shape = (H, W, 3) if rng.random() < 0.7 else (H, W)
        img = rng.integers(0, 256, shape, dtype=np.uint8)
        x0, x1 = sorted(int(v) for v in rng.integers(0, W + 1, 2))
        y0, y1 = sorted(int(v) for v in rng.integers(0, H + 1, 2))
        if x1 == x0 or y1 == y0:
            continue
        st = int(rng.integers(1, 6))
        got = subsample(img, (x0, y0, x1, y1), st)
        want = img[y0:y1:st, x0:x1:st]
        assert got.shape == want.shape and np.array_equal(got, want), seed
