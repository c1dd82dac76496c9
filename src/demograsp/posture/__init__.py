"""Hand posture: eigen-hands on the tracker's weight images -> grasp type -> Barrett
configuration (paper §IV-B)."""

from demograsp.posture.barrett import BarrettConfig, barrett_for, load_barrett_map
from demograsp.posture.eigenhands import EigenHands, normalize_hand

__all__ = ["BarrettConfig", "EigenHands", "barrett_for", "load_barrett_map", "normalize_hand",
           "bundled_model_path", "load_bundled_model"]


def bundled_model_path():
    """The posture model shipped with the package (trained on studio recordings)."""
    from pathlib import Path

    return Path(__file__).resolve().parent.parent / "data" / "posture_model.npz"


def load_bundled_model() -> EigenHands:
    """The bundled model; a ConfigError saying how to make one when it is missing."""
    from demograsp.errors import ConfigError

    path = bundled_model_path()
    if not path.is_file():
        raise ConfigError("no bundled posture model; train one with `demograsp posture train "
                          "RECORDING... --out model.npz` and pass --posture model.npz", path)
    return EigenHands.load(path)
