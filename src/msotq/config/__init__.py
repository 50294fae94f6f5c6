"""The one configuration model: a frozen root with a nested section per stage.

Defaults live in code; a YAML file overrides any subset. Unknown keys are an error.
"""

from __future__ import annotations

import textwrap
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, Field, ValidationError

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
    """Every setting of the stack, one section per stage."""

    sim: SimConfig = Field(SimConfig(), description="The simulated world, robots and sensors (evaluation's side).")
    planning: PlanningConfig = Field(PlanningConfig(), description="OctoMap, the peacock library, S = M ∘ D, "
                                                                   "recovery and the velocity MPC.")
    fusion: FusionConfig = Field(FusionConfig(), description="The GTSAM graph fusing the LIO, the VO and the IMU.")
    locomotion: LocomotionConfig = Field(LocomotionConfig(), description="The trot controller and its joint PD.")
    lio: LioConfig = Field(LioConfig(), description="LiDAR-inertial odometry: the iEKF on the ikd-Tree.")
    perception: PerceptionConfig = Field(PerceptionConfig(), description="Detector, target locator, tracker and "
                                                                         "LiDAR follower.")
    vo: VoConfig = Field(VoConfig(), description="Stereo visual(-inertial) odometry.")
    mission: MissionConfig = Field(MissionConfig(), description="The closed loop's rates, start-up and map policy.")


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


def with_overrides(cfg: MsotqConfig, overrides: dict[str, Any]) -> MsotqConfig:
    """`cfg` with `overrides` (nested dicts) on top, validated like a file."""
    return load_config(None, overrides=_merge(cfg.model_dump(mode="json"), overrides))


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


def explained_yaml(cfg: BaseModel, indent: int = 0) -> str:
    """The config as YAML with each field's `description` as a comment above it
    (`msotq dump-config --explain`); it loads back to the same config."""
    pad = " " * indent
    data = cfg.model_dump(mode="json")
    lines: list[str] = []
    for name, info in type(cfg).model_fields.items():
        value = getattr(cfg, name)
        if info.description:
            lines += [f"{pad}# {line}" for line in textwrap.wrap(info.description, 96 - indent)]
        if isinstance(value, BaseModel):
            lines.append(f"{pad}{name}:")
            lines.append(explained_yaml(value, indent + 2).rstrip("\n"))
        else:
            lines.append(pad + yaml.safe_dump({name: data[name]}, default_flow_style=True, sort_keys=False,
                                              width=10**6).strip()[1:-1])
    return "\n".join(lines) + "\n"


def save_config(cfg: MsotqConfig, out_dir: str | Path) -> Path:
    """Write the effective config next to a run's results."""
    p = Path(out_dir) / "config.yaml"
    p.write_text(config_to_yaml(cfg))
    return p


def changes_from_defaults(path: str | Path) -> dict[str, Any]:
    """What a saved config.yaml sets otherwise than the defaults, as dotted keys, read as plain YAML so
    other versions still read; a key this code lacks keeps the file's value, a missing one "<absent>"."""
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


__all__ = ["MsotqConfig", "changes_from_defaults", "config_to_yaml", "explained_yaml", "load_config", "save_config",
           "with_overrides"]
