"""Small file helpers every stage shares: atomic writes, CSV tables as dicts of arrays, WAV.

Tables are `dict[str, np.ndarray]` (one array per column) — arrays at module borders. Writes go
to a temporary file in the target folder and are renamed into place, so a crash never leaves a
half-written file where a good one was.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import tempfile
from pathlib import Path
from typing import Iterator

import numpy as np

from demograsp.errors import DemograspError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def default_mode(directory: bool = False) -> int:
    """The mode a plain open()/mkdir() would give (mkstemp/mkdtemp make 0600/0700)."""
    return (0o777 if directory else 0o666) & ~_umask()


@contextlib.contextmanager
def atomic_path(path: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside `path`; on success rename it onto `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix,
                               dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, default_mode())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_text_atomic(path: str | Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_npz(path: str | Path, arrays: dict) -> None:
    """Arrays to a compressed .npz, atomically (models are read back with allow_pickle=False)."""
    with atomic_path(path, suffix=".npz") as tmp:
        with open(tmp, "wb") as f:
            np.savez_compressed(f, **arrays)


def write_json(path: str | Path, obj) -> None:
    write_text_atomic(path, json.dumps(obj, indent=2, default=_json_default) + "\n")


def read_json(path: str | Path):
    path = Path(path)
    if not path.is_file():
        raise DemograspError("file not found", path)
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DemograspError(f"not valid JSON ({exc})", path) from None


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _fmt(v) -> str:
    if isinstance(v, (float, np.floating)):
        return repr(float(v)) if np.isfinite(v) else ("nan" if np.isnan(v) else str(float(v)))
    if isinstance(v, (bool, np.bool_)):
        return "1" if v else "0"
    return str(v)


def table_to_csv(columns: dict[str, np.ndarray | list]) -> str:
    names = list(columns)
    cols = [np.asarray(columns[n]) for n in names]
    n = len(cols[0]) if cols else 0
    for name, c in zip(names, cols):
        if len(c) != n:
            raise ValueError(f"column {name!r} has {len(c)} rows, expected {n}")
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(names)
    for i in range(n):
        w.writerow([_fmt(c[i]) for c in cols])
    return buf.getvalue()


def write_csv(path: str | Path, columns: dict[str, np.ndarray | list]) -> None:
    """Write columns (equal length) as CSV with a header, atomically."""
    write_text_atomic(path, table_to_csv(columns))


def read_csv(path: str | Path, required: tuple[str, ...] = ()) -> dict[str, np.ndarray]:
    """Read a headed CSV into columns; numeric columns become float (or int) arrays."""
    path = Path(path)
    if not path.is_file():
        raise DemograspError("file not found", path)
    try:
        with open(path, newline="") as f:
            rows = list(csv.reader(f))
    except (OSError, UnicodeDecodeError) as exc:
        raise DemograspError(f"cannot read CSV ({exc})", path) from None
    if not rows:
        raise DemograspError("empty CSV file (no header)", path)
    header = [h.strip() for h in rows[0]]
    missing = [c for c in required if c not in header]
    if missing:
        raise DemograspError(f"missing column(s) {', '.join(missing)}; has {', '.join(header)}",
                             path)
    body = [r for r in rows[1:] if r]
    for k, r in enumerate(body):
        if len(r) != len(header):
            raise DemograspError(f"row {k + 2} has {len(r)} fields, header has {len(header)}",
                                 path)
    out: dict[str, np.ndarray] = {}
    for j, name in enumerate(header):
        raw = [r[j] for r in body]
        out[name] = _parse_column(raw)
    return out


def _parse_column(raw: list[str]) -> np.ndarray:
    try:
        vals = np.array([float(v) for v in raw], dtype=float)
    except ValueError:
        return np.array(raw, dtype=object)
    if vals.size and np.all(np.isfinite(vals)) and np.all(vals == np.round(vals)) and all(
            "." not in v and "e" not in v.lower() for v in raw):
        return vals.astype(np.int64)
    return vals


def read_wav(path: str | Path, target_sr: int | None = None) -> tuple[np.ndarray, int]:
    """Read a WAV as float32 mono in [-1, 1]; resample to `target_sr` if given."""
    from scipy.io import wavfile
    from scipy.signal import resample_poly

    path = Path(path)
    if not path.is_file():
        raise DemograspError("audio file not found", path)
    try:
        sr, data = wavfile.read(str(path))
    except (ValueError, OSError) as exc:
        raise DemograspError(f"not a readable WAV file ({exc})", path) from None
    if data.dtype.kind == "i":
        x = data.astype(np.float32) / float(np.iinfo(data.dtype).max)
    elif data.dtype.kind == "u":
        x = (data.astype(np.float32) - 128.0) / 128.0
    else:
        x = data.astype(np.float32)
    if x.ndim == 2:
        x = x.mean(axis=1)
    if target_sr and sr != target_sr:
        g = np.gcd(int(sr), int(target_sr))
        x = resample_poly(x, target_sr // g, sr // g).astype(np.float32)
        sr = target_sr
    return x, int(sr)


def write_wav(path: str | Path, samples: np.ndarray, sr: int) -> None:
    """Write float samples in [-1, 1] as 16-bit PCM mono, atomically."""
    from scipy.io import wavfile

    x = np.clip(np.asarray(samples, float), -1.0, 1.0)
    with atomic_path(path) as tmp:
        wavfile.write(str(tmp), int(sr), (x * 32767.0).astype(np.int16))
