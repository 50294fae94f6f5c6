"""The one configuration model: a frozen root with a nested section per stage.

Defaults live in code; a YAML file overrides any subset. Unknown keys are an error.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from msotq.config.base import Section
from msotq.config.lio import LioConfig
from msotq.config.mission import MissionConfig
from msotq.config.locomotion import LocomotionConfig
from msotq.config.fusion import FusionConfig
from msotq.config.planning import PlanningConfig
from msotq.config.perception import PerceptionConfig
from msotq.config.sim import SimConfig
from msotq.config.vo import VoConfig
from msotq.errors import ConfigError


class MsotqConfig(Section):
    sim: SimConfig = SimConfig()
    planning: PlanningConfig = PlanningConfig()
    fusion: FusionConfig = FusionConfig()
    locomotion: LocomotionConfig = LocomotionConfig()
    lio: LioConfig = LioConfig()
    perception: PerceptionConfig = PerceptionConfig()
    vo: VoConfig = VoConfig()
    mission: MissionConfig = MissionConfig()


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> MsotqConfig:
    """Defaults, then the YAML file (if any), then `overrides` (nested dicts)."""
    data = {} if path is None else _read_mapping(Path(path))
    if overrides:
        data = _merge(data, overrides)
    try:
        return MsotqConfig.model_validate(data)
    except ValidationError as e:
        where = str(path) if path is not None else "config"
        err = e.errors()[0]
        field = ".".join(str(x) for x in err["loc"])
        raise ConfigError(f"{where}: field '{field}': {err['msg']}") from e


def _read_mapping(p: Path) -> dict[str, Any]:
    """A config file's YAML mapping ({} for an empty file), or a ConfigError naming the file."""
    try:
        loaded = yaml.safe_load(p.read_text())
    except OSError as e:
        raise ConfigError(f"{p}: cannot read config file ({e.strerror})") from e
    except yaml.YAMLError as e:
        raise ConfigError(f"{p}: not valid YAML ({e})") from e
    if loaded is not None and not isinstance(loaded, dict):
        raise ConfigError(f"{p}: expected a mapping at the top level, got {type(loaded).__name__}")
    return loaded or {}


def _merge(a: dict[str, Any], b: dict[str, Any]) -> dict[str, Any]:
    out = dict(a)
    for k, v in b.items():
        out[k] = _merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def config_to_yaml(cfg: MsotqConfig) -> str:
    return yaml.safe_dump(cfg.model_dump(mode="json"), sort_keys=False)


def save_config(cfg: MsotqConfig, out_dir: str | Path) -> Path:
    """Write the effective config next to a run's results."""
    p = Path(out_dir) / "config.yaml"
    p.write_text(config_to_yaml(cfg))
    return p


def changes_from_defaults(path: str | Path) -> dict[str, Any]:
    """What a run's saved config.yaml sets otherwise than this code's defaults, as dotted keys
    (`perception.lidar_follow.search_enabled`): how a bench table says which settings made a
    run. Read as plain YAML, so that a config from another version of the code still reads: a
    key this code lacks maps to the file's value, one the file lacks to "<absent>"."""
    ours, theirs = _flatten(MsotqConfig().model_dump(mode="json")), _flatten(_read_mapping(Path(path)))
    absent = "<absent>"
    return {k: theirs.get(k, absent) for k in sorted(ours.keys() | theirs.keys())
            if ours.get(k, absent) != theirs.get(k, absent)}


def _flatten(d: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


__all__ = ["MsotqConfig", "load_config", "save_config", "config_to_yaml", "changes_from_defaults"]
