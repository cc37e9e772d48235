"""Schema-checked configuration (pydantic 2): the user-facing side of the pure core's
parameters. Every model forbids unknown keys, so a typo is an error that names the key."""

from companion.config.errors import ConfigError, load_yaml_mapping, validate
from companion.config.geo import GeoOrigin
from companion.config.guidance import GuidanceConfig
from companion.config.obstacles import ObstacleConfig
from companion.config.target import TargetConfig

__all__ = [
    "ConfigError",
    "GeoOrigin",
    "GuidanceConfig",
    "ObstacleConfig",
    "TargetConfig",
    "load_yaml_mapping",
    "validate",
]
