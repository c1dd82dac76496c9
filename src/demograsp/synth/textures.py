"""Procedural textures of the studio: skin-hued wood grain and printed object surfaces.

Why procedural: the paper's difficulty (section V, Fig. 4) is a wooden table whose colour
overlaps skin, so the wood must be *made* to overlap skin in hue and saturation while keeping
oriented grain lines (which LBP sees and smooth skin lacks); and the objects need dense printed
detail (labels, text, patterns) so SIFT (Lowe) finds them. Everything is drawn with numpy/cv2
from a fixed seed, so the shipped PNGs under `synth/assets/` can be regenerated bit for bit
(`python -m demograsp.synth.textures`).

Images are BGR uint8 (OpenCV order). Atlas layouts (which pixel rectangle is which face) are
in `ATLAS_LAYOUT` and used by `synth/meshes.py` to write texture coordinates.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

ASSETS = Path(__file__).with_name("assets")

# texture name -> (width, height) of the PNG
TEXTURE_SIZES: dict[str, tuple[int, int]] = {
    "wood": (1024, 1024),
    "bottle": (1024, 512),
    "box": (1024, 768),
    "book": (1024, 768),
}

# atlas cells as (x0, y0, x1, y1) fractions of the image, image row 0 at the top.
# box/book: faces +x, -x, +y, -y, +z (top), -z (bottom) of the object's own frame.
_CELLS_3x2 = {
    "+z": (0.0, 0.0, 1 / 3, 0.5), "-x": (1 / 3, 0.0, 2 / 3, 0.5), "+x": (2 / 3, 0.0, 1.0, 0.5),
    "+y": (0.0, 0.5, 1 / 3, 1.0), "-y": (1 / 3, 0.5, 2 / 3, 1.0), "-z": (2 / 3, 0.5, 1.0, 1.0),
}
ATLAS_LAYOUT: dict[str, dict[str, tuple[float, float, float, float]]] = {
    "box": _CELLS_3x2,
    "book": _CELLS_3x2,
}


def _smooth_noise(rng: np.random.Generator, h: int, w: int, scale: int) -> np.ndarray:
    """Band-limited noise in [-1, 1]: random grid upsampled with cubic interpolation."""
    g = rng.standard_normal((max(2, h // scale + 2), max(2, w // scale + 2))).astype(np.float32)
    up = cv2.resize(g, (w + 2 * scale, h + 2 * scale), interpolation=cv2.INTER_CUBIC)
    up = up[scale:scale + h, scale:scale + w]
    return up / (np.abs(up).max() + 1e-6)


def wood_texture(size: tuple[int, int] = (1024, 1024), seed: int = 11, period: float = 16.0,
                 sharpness: float = 6.0, line_depth: float = 70.0, pore_depth: float = 60.0,
                 pore_density: float = 0.12) -> np.ndarray:
    """Wood grain in skin hues: HSV hue ~8-15 (OpenCV 0-180), saturation ~80-150, with long
    oriented grain lines (along x): warped growth-ring bands, plus thin dark "pore" streaks
    2-3 texels wide at random rows (the detail that survives at camera scale, where one pixel
    covers 1-3 texels, and gives the wood an oriented LBP texture that smooth skin lacks)."""
    w, h = size
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    warp = 38.0 * _smooth_noise(rng, h, w, 160) + 9.0 * _smooth_noise(rng, h, w, 40)
    # rings: sinusoid across the grain (y), warped; sharpened into thin dark lines
    phase = (yy + warp) / period
    rings = 0.5 + 0.5 * np.sin(2 * np.pi * phase)
    lines = rings ** sharpness
    # pores: sparse thin streaks along the grain, following the same warp, broken along x
    rows = rng.standard_normal(h + 64).astype(np.float32)
    row_of = np.clip(np.round(yy + warp * 0.98).astype(int), -32, h + 31) + 32
    on = rows[row_of] > np.quantile(rows, 1.0 - pore_density)
    breaks = cv2.resize(rng.random((h, w // 24 + 2)).astype(np.float32), (w, h),
                        interpolation=cv2.INTER_LINEAR)
    pores = on.astype(np.float32) * (breaks > 0.35) * (0.6 + 0.4 * breaks)
    pores = cv2.dilate(pores, np.ones((2, 1), np.uint8))
    pores = cv2.GaussianBlur(pores, (0, 0), sigmaX=2.0, sigmaY=0.5)
    blotch = _smooth_noise(rng, h, w, 90)
    hue = 11.0 + 2.5 * blotch + 1.5 * lines + 1.0 * pores
    sat = 110.0 + 30.0 * lines + 15.0 * blotch + 20.0 * pores
    val = 205.0 - line_depth * lines - pore_depth * pores + 10.0 * blotch
    hsv = np.stack([np.clip(hue, 0, 179), np.clip(sat, 0, 255), np.clip(val, 0, 255)], -1)
    # grain along the image's v axis, which the table mesh maps to the robot's x (the depth
    # direction of the robot's view): across-grain detail then runs along image rows, where
    # perspective does not compress it
    hsv = np.ascontiguousarray(hsv.transpose(1, 0, 2))
    return cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2BGR)


def _text(img: np.ndarray, s: str, org: tuple[int, int], scale: float, color, thick: int,
          font: int = cv2.FONT_HERSHEY_DUPLEX) -> None:
    cv2.putText(img, s, org, font, scale, color, thick, cv2.LINE_AA)


def _pattern_block(img: np.ndarray, rect: tuple[int, int, int, int], rng: np.random.Generator,
                   palette: list[tuple[int, int, int]], n: int = 40) -> None:
    """Random circles, triangles, bars and small glyphs: corners and blobs for SIFT."""
    x0, y0, x1, y1 = rect
    for _ in range(n):
        kind = rng.integers(0, 4)
        c = tuple(int(v) for v in palette[rng.integers(0, len(palette))])
        cx, cy = int(rng.integers(x0, x1)), int(rng.integers(y0, y1))
        r = int(rng.integers(4, max(6, (x1 - x0) // 10)))
        if kind == 0:
            cv2.circle(img, (cx, cy), r, c, -1, cv2.LINE_AA)
        elif kind == 1:
            pts = np.array([[cx, cy - r], [cx - r, cy + r], [cx + r, cy + r]], np.int32)
            cv2.fillPoly(img, [pts], c, cv2.LINE_AA)
        elif kind == 2:
            cv2.rectangle(img, (cx - r, cy - r // 3), (cx + r, cy + r // 3), c, -1)
        else:
            glyph = "".join(chr(int(v)) for v in rng.integers(65, 91, 2))
            _text(img, glyph, (cx - r, cy + r // 2), r / 14.0, c, 2)


def bottle_texture(size: tuple[int, int] = (1024, 512), seed: int = 12) -> np.ndarray:
    """Wrap-around bottle texture: u = angle, v = height (top row = top of the bottle).
    A green plastic bottle with a white/blue label band carrying a brand name and patterns."""
    w, h = size
    rng = np.random.default_rng(seed)
    img = np.empty((h, w, 3), np.uint8)
    img[:] = (70, 120, 40)                          # green plastic (BGR)
    y0, y1 = int(0.30 * h), int(0.78 * h)           # label band
    img[y0:y1] = (245, 245, 240)
    cv2.rectangle(img, (0, y0), (w, y0 + 24), (160, 60, 20), -1)
    cv2.rectangle(img, (0, y1 - 24), (w, y1), (160, 60, 20), -1)
    for k in range(2):                               # the brand twice round the bottle
        xo = k * w // 2
        _text(img, "AQUA", (xo + 40, y0 + 110), 3.0, (150, 40, 10), 6)
        _text(img, "VITA", (xo + 60, y0 + 175), 2.2, (30, 30, 200), 4)
        _pattern_block(img, (xo + 300, y0 + 40, xo + 500, y1 - 40), rng,
                       [(200, 80, 0), (0, 140, 255), (40, 40, 40), (0, 0, 180)], 25)
    for i in range(0, w, 16):                        # barcode-ish ticks
        if rng.random() < 0.6:
            cv2.line(img, (i, y1 - 60), (i, y1 - 32), (20, 20, 20), int(rng.integers(1, 5)))
    # ridges on the plastic above and below the label
    for yy in list(range(8, y0 - 6, 22)) + list(range(y1 + 14, h - 6, 22)):
        cv2.line(img, (0, yy), (w, yy), (40, 90, 25), 3)
    return img


def _cell_px(layout: dict, face: str, w: int, h: int) -> tuple[int, int, int, int]:
    x0, y0, x1, y1 = layout[face]
    return int(x0 * w), int(y0 * h), int(x1 * w), int(y1 * h)


def box_texture(size: tuple[int, int] = (1024, 768), seed: int = 13) -> np.ndarray:
    """A printed cereal-box-like carton: every face different (brand, patterns, text)."""
    w, h = size
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w, 3), np.uint8)
    colors = {"+x": (30, 140, 230), "-x": (40, 60, 200), "+y": (200, 200, 40),
              "-y": (60, 180, 60), "+z": (230, 230, 230), "-z": (120, 120, 120)}
    words = {"+x": "CRUNCH", "-x": "OATS", "+y": "FIBRE", "-y": "MUESLI", "+z": "TOP",
             "-z": "BASE"}
    palette = [(20, 20, 20), (250, 250, 250), (0, 0, 160), (160, 30, 30), (0, 200, 255)]
    for face, (x0, y0, x1, y1) in ((f, _cell_px(ATLAS_LAYOUT["box"], f, w, h))
                                   for f in ATLAS_LAYOUT["box"]):
        img[y0:y1, x0:x1] = colors[face]
        cv2.rectangle(img, (x0 + 6, y0 + 6), (x1 - 6, y1 - 6), (25, 25, 25), 4)
        _pattern_block(img, (x0 + 15, y0 + 110, x1 - 15, y1 - 20), rng, palette, 45)
        _text(img, words[face], (x0 + 20, y0 + 80), 1.6, (255, 255, 255), 5)
        _text(img, words[face], (x0 + 20, y0 + 80), 1.6, (20, 20, 20), 2)
    return img


def book_texture(size: tuple[int, int] = (1024, 768), seed: int = 14) -> np.ndarray:
    """A book lying flat: +z is the front cover (title, illustration), -z the back cover,
    the long sides are the spine (-y) and the page edges (the other three)."""
    w, h = size
    rng = np.random.default_rng(seed)
    img = np.zeros((h, w, 3), np.uint8)
    L = ATLAS_LAYOUT["book"]
    cover = (110, 30, 20)                            # dark blue (BGR)
    for face in ("+z", "-z"):
        x0, y0, x1, y1 = _cell_px(L, face, w, h)
        img[y0:y1, x0:x1] = cover
        cv2.rectangle(img, (x0 + 10, y0 + 10), (x1 - 10, y1 - 10), (40, 200, 230), 3)
    x0, y0, x1, y1 = _cell_px(L, "+z", w, h)
    _text(img, "ROBOT", (x0 + 30, y0 + 70), 1.7, (60, 220, 255), 4)
    _text(img, "GRASPING", (x0 + 22, y0 + 120), 1.15, (240, 240, 240), 2)
    _pattern_block(img, (x0 + 30, y0 + 150, x1 - 30, y1 - 60), rng,
                   [(60, 220, 255), (240, 240, 240), (40, 40, 220), (90, 160, 60)], 40)
    _text(img, "A. Author", (x0 + 30, y1 - 25), 0.8, (200, 200, 200), 1)
    x0, y0, x1, y1 = _cell_px(L, "-z", w, h)
    for k in range(9):
        cv2.line(img, (x0 + 30, y0 + 60 + 30 * k), (x1 - 30 - 20 * (k % 3), y0 + 60 + 30 * k),
                 (200, 200, 200), 2)
    for face in ("+x", "-x", "+y"):                 # page edges: cream with fine lines
        x0, y0, x1, y1 = _cell_px(L, face, w, h)
        img[y0:y1, x0:x1] = (200, 232, 242)
        for yy in range(y0, y1, 5):
            cv2.line(img, (x0, yy), (x1, yy), (170, 205, 220), 1)
    x0, y0, x1, y1 = _cell_px(L, "-y", w, h)      # spine
    img[y0:y1, x0:x1] = cover
    _text(img, "ROBOT GRASPING", (x0 + 20, (y0 + y1) // 2 + 12), 1.1, (60, 220, 255), 2)
    return img


GENERATORS = {"wood": wood_texture, "bottle": bottle_texture, "box": box_texture,
              "book": book_texture}


def texture_path(name: str) -> Path:
    return ASSETS / f"{name}.png"


def load_texture(name: str) -> np.ndarray:
    """The shipped PNG (BGR uint8); regenerated in memory if the file is absent."""
    p = texture_path(name)
    img = cv2.imread(str(p), cv2.IMREAD_COLOR) if p.is_file() else None
    return img if img is not None else GENERATORS[name](TEXTURE_SIZES[name])


def texture_png_bytes(name: str) -> bytes:
    """PNG bytes for MuJoCo's asset dictionary."""
    p = texture_path(name)
    if p.is_file():
        return p.read_bytes()
    ok, buf = cv2.imencode(".png", GENERATORS[name](TEXTURE_SIZES[name]))
    return buf.tobytes()


def write_assets(folder: Path = ASSETS) -> list[Path]:
    """(Re)generate every texture PNG into `folder` (development step; files are shipped)."""
    from demograsp.io import atomic_path

    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for name, gen in GENERATORS.items():
        p = folder / f"{name}.png"
        with atomic_path(p) as tmp:
            cv2.imwrite(str(tmp), gen(TEXTURE_SIZES[name]))
        out.append(p)
    return out


if __name__ == "__main__":
    for p in write_assets():
        print(p)
