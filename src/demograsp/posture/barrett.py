"""Grasp type -> Barrett BH8 configuration, from a user-editable TOML file (paper §IV-B: the
mapping from hand postures to Barrett configurations is chosen offline in advance).

The packaged default is `barrett.toml` beside this module; a user's copy is read from an
explicit path or from $DEMOGRASP_BARRETT. Format: one table per grasp type with `spread_rad`,
`fingers_rad` (3 proximal closure targets) and `preshape_rad` (3 angles before the approach).
"""

from __future__ import annotations

import os
import tomllib
from dataclasses import dataclass
from pathlib import Path

from demograsp.errors import ConfigError

DEFAULT_PATH = Path(__file__).with_name("barrett.toml")
ENV_VAR = "DEMOGRASP_BARRETT"
SPREAD_RANGE = (0.0, 3.1416)          # BH8 spread joint, rad
FINGER_RANGE = (0.0, 2.44)            # BH8 proximal joints, rad


@dataclass(frozen=True)
class BarrettConfig:
    """One Barrett BH8 hand configuration for a grasp type."""

    grasp_type: str
    spread_rad: float
    fingers_rad: tuple[float, float, float]
    preshape_rad: tuple[float, float, float]

    def to_json(self) -> dict:
        """The skill / demonstration record's `barrett` field."""
        return {"spread_rad": self.spread_rad, "fingers_rad": list(self.fingers_rad),
                "preshape_rad": list(self.preshape_rad)}


def config_path(path: str | Path | None = None) -> Path:
    """Which file to read: `path`, else $DEMOGRASP_BARRETT, else the packaged default."""
    if path is not None:
        return Path(path)
    env = os.environ.get(ENV_VAR)
    return Path(env) if env else DEFAULT_PATH


def _triple(value, path: Path, where: str) -> tuple[float, float, float]:
    if not isinstance(value, list) or len(value) != 3:
        raise ConfigError(f"{where} must be a list of 3 numbers", path)
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{where} must be a list of 3 numbers", path) from None
    for v in out:
        if not FINGER_RANGE[0] <= v <= FINGER_RANGE[1]:
            raise ConfigError(f"{where} value {v} is outside {FINGER_RANGE} rad", path)
    return out  # type: ignore[return-value]


def load_barrett_map(path: str | Path | None = None) -> dict[str, BarrettConfig]:
    """Read and check the grasp-type -> Barrett configuration table."""
    p = config_path(path)
    if not p.is_file():
        raise ConfigError("Barrett configuration file not found", p)
    try:
        data = tomllib.loads(p.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"not valid TOML ({exc})", p) from None
    out: dict[str, BarrettConfig] = {}
    for name, table in data.items():
        if not isinstance(table, dict):
            raise ConfigError(f"[{name}] must be a table", p)
        for key in ("spread_rad", "fingers_rad"):
            if key not in table:
                raise ConfigError(f"[{name}] lacks {key!r}", p)
        try:
            spread = float(table["spread_rad"])
        except (TypeError, ValueError):
            raise ConfigError(f"[{name}] spread_rad must be a number", p) from None
        if not SPREAD_RANGE[0] <= spread <= SPREAD_RANGE[1]:
            raise ConfigError(f"[{name}] spread_rad {spread} is outside {SPREAD_RANGE}", p)
        fingers = _triple(table["fingers_rad"], p, f"[{name}] fingers_rad")
        pre = _triple(table.get("preshape_rad", [0.0, 0.0, 0.0]), p, f"[{name}] preshape_rad")
        if any(a > b + 1e-9 for a, b in zip(pre, fingers)):
            raise ConfigError(f"[{name}] preshape_rad must not exceed fingers_rad", p)
        out[name] = BarrettConfig(name, spread, fingers, pre)
    if not out:
        raise ConfigError("no grasp types defined", p)
    return out


def barrett_for(grasp_type: str, path: str | Path | None = None) -> BarrettConfig:
    """The Barrett configuration of one grasp type."""
    table = load_barrett_map(path)
    if grasp_type not in table:
        raise ConfigError(f"grasp type {grasp_type!r} has no Barrett configuration (known: "
                          f"{', '.join(table)})", config_path(path))
    return table[grasp_type]
