"""The whole pipeline configuration: every stage's section collected here, at the top, and
read from one commented TOML file (``mocap.toml`` is the documented default).
"""
from __future__ import annotations

import tomllib
from pathlib import Path

from ..errors import ConfigError
from ..config import Config, _build, parse_override
from ..acquisition.config import AcquisitionConfig
from ..animation.contacts import ContactsConfig
from ..animation.smoothing import SmoothingConfig
from ..bottomup.registration import BottomUpConfig
from ..io.take_config import TakeConfig
from ..tracking.bone_lengths import BoneLengthConfig
from ..tracking.refinement import RefinementConfig
from ..tracking.config import TrackingConfig
from ..vision.silhouette_config import SilhouetteConfig
from ..vision.visual_hull import HullConfig

__all__ = ['load_config', 'DEFAULT_CONFIG_PATH', 'section_types']

DEFAULT_CONFIG_PATH = Path(__file__).resolve().parents[2] / "mocap.toml"


def section_types() -> dict[str, type]:
    """Section name -> dataclass, each defined with the stage that uses it."""
    return {"take": TakeConfig, "silhouettes": SilhouetteConfig, "visual_hull": HullConfig,
            "bottom_up": BottomUpConfig, "acquisition": AcquisitionConfig,
            "bone_lengths": BoneLengthConfig, "refinement": RefinementConfig, "tracking": TrackingConfig,
            "smoothing": SmoothingConfig, "contacts": ContactsConfig}


def load_config(path=None, overrides=()) -> Config:
    """Read ``path`` (default: the packaged mocap.toml), apply ``overrides``, validate.

    ``overrides`` is an iterable of ``"section.key=value"`` strings or (section, key, value).
    """
    path = Path(path) if path is not None else DEFAULT_CONFIG_PATH
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"configuration file {path} does not exist") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None
    types = section_types()
    for item in overrides:
        s, k, v = parse_override(item) if isinstance(item, str) else item
        if s not in types:
            raise ConfigError(f"override {s}.{k}: unknown section [{s}]; valid: {', '.join(sorted(types))}")
        data.setdefault(s, {})[k] = v
    unknown = sorted(set(data) - set(types))
    if unknown:
        raise ConfigError(f"{path}: unknown section(s) {', '.join('[' + u + ']' for u in unknown)}; "
                          f"valid sections: {', '.join(sorted(types))}")
    sections = {}
    for name, cls in types.items():
        table = data.get(name, {})
        if not isinstance(table, dict):
            raise ConfigError(f"{path}: [{name}] must be a table")
        sections[name] = _build(cls, table, f"{path.name} [{name}]")
    return Config(sections=sections, source=str(path))
