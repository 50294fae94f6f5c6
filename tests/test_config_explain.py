"""`msotq dump-config --explain`: every setting carries the reason it has its value, and the
explained YAML is still a config that loads back to the same settings."""

from __future__ import annotations

import yaml
from pydantic import BaseModel

from msotq.cli import main
from msotq.config import MsotqConfig, explained_yaml, load_config


def _fields(model: BaseModel, prefix: str = ""):
    for name, info in type(model).model_fields.items():
        value = getattr(model, name)
        yield f"{prefix}{name}", info
        if isinstance(value, BaseModel):
            yield from _fields(value, f"{prefix}{name}.")


def test_every_setting_has_a_description() -> None:
    missing = [key for key, info in _fields(MsotqConfig()) if not (info.description or "").strip()]
    assert not missing, missing


def test_the_explained_yaml_loads_back_to_the_same_config(tmp_path) -> None:
    text = explained_yaml(load_config())
    assert MsotqConfig.model_validate(yaml.safe_load(text)) == load_config()
    changed = load_config(overrides={"mission": {"plan_rate_hz": 5.0}})
    path = tmp_path / "explained.yaml"
    path.write_text(explained_yaml(changed))
    assert load_config(path) == changed
    # Each description stands as a comment right above its key.
    lines = text.splitlines()
    i = next(k for k, line in enumerate(lines) if line.strip().startswith("plan_rate_hz:"))
    assert lines[i - 1].strip().startswith("# ")


def test_dump_config_explain_prints_it(capsys) -> None:
    assert main(["dump-config", "--explain"]) == 0
    assert capsys.readouterr().out == explained_yaml(load_config())
