"""Configuration model and the CLI's error contract."""

from pathlib import Path

import pytest
import yaml

from msotq.cli import main
from msotq.config import MsotqConfig, changes_from_defaults, load_config, save_config
from msotq.errors import ConfigError


def test_defaults_round_trip_through_yaml(tmp_path: Path) -> None:
    cfg = load_config()
    p = save_config(cfg, tmp_path)
    assert load_config(p) == cfg


def test_yaml_overrides_a_subset(tmp_path: Path) -> None:
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump({"sim": {"lidar": {"rate_hz": 20.0}}}))
    cfg = load_config(p)
    assert cfg.sim.lidar.rate_hz == 20.0
    assert cfg.sim.imu == MsotqConfig().sim.imu


def test_a_saved_config_names_what_it_sets_otherwise_than_the_defaults(tmp_path: Path) -> None:
    """What bench tables quote to say which settings made a run: the defaults give nothing, an
    override its one dotted key; a key of another code version, or one the file lacks, shows."""
    save_config(MsotqConfig(), tmp_path)
    assert changes_from_defaults(tmp_path / "config.yaml") == {}
    cfg = load_config(overrides={"perception": {"lidar_follow": {"search_enabled": False}}})
    save_config(cfg, tmp_path)
    assert changes_from_defaults(tmp_path / "config.yaml") == {"perception.lidar_follow.search_enabled": False}
    data = yaml.safe_load((tmp_path / "config.yaml").read_text())
    del data["perception"]["lidar_follow"]["search_speed_mps"]
    data["perception"]["lidar_follow"]["old_knob_m"] = 2.0
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(data))
    assert changes_from_defaults(tmp_path / "config.yaml") == {
        "perception.lidar_follow.old_knob_m": 2.0, "perception.lidar_follow.search_enabled": False,
        "perception.lidar_follow.search_speed_mps": "<absent>"}
    (tmp_path / "bad.yaml").write_text("- a list\n")
    with pytest.raises(ConfigError, match="bad.yaml: expected a mapping"):
        changes_from_defaults(tmp_path / "bad.yaml")


def test_config_is_frozen() -> None:
    cfg = load_config()
    with pytest.raises(Exception):
        cfg.sim.lidar.rate_hz = 5.0  # type: ignore[misc]


def test_unknown_key_names_the_field(tmp_path: Path) -> None:
    p = tmp_path / "c.yaml"
    p.write_text("sim:\n  lidar:\n    beams_typo: 3\n")
    with pytest.raises(ConfigError, match=r"c.yaml: field 'sim.lidar.beams_typo'"):
        load_config(p)


def test_cli_version(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["--version"]) == 0
    assert "core" in capsys.readouterr().out


def test_cli_dump_config_is_valid_yaml(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["dump-config"]) == 0
    assert MsotqConfig.model_validate(yaml.safe_load(capsys.readouterr().out)) == MsotqConfig()


def test_cli_unknown_config_key_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text("nonsense: 1\n")
    assert main(["dump-config", "--config", str(p)]) == 2
    err = capsys.readouterr().err
    assert "bad.yaml" in err and "nonsense" in err


@pytest.mark.parametrize(
    "args, needle",
    [
        (["sim", "record", "--duration", "-1"], "--duration"),
        (["sim", "record", "--scenario", "moon"], "scenario"),
    ],
)
def test_cli_record_bad_input_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], needle: str) -> None:
    assert main([*args, "--out", str(tmp_path / "o")]) == 2
    assert needle in capsys.readouterr().err


def test_cli_record_unwritable_out_exits_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["sim", "record", "--duration", "1", "--out", str(blocker / "sub")]) == 2
    assert "output folder" in capsys.readouterr().err


def test_calibration_yaml_round_trip(tmp_path: Path) -> None:
    import numpy as np

    from msotq.calibration import Calibration
    from msotq.geometry import R_from_rpy, make_T
    from msotq.types import CameraInfo

    K = np.array([[200.0, 0, 160], [0, 200.0, 120], [0, 0, 1]])
    cal = Calibration(T_base_lidar=make_T(R_from_rpy(0.1, 0.2, 0.3), np.array([0.2, 0, 0.1])),
                      cam_left=CameraInfo(320, 240, K, frame_id="cam_left"), stereo_baseline_m=0.12)
    back = Calibration.load_yaml(cal.save_yaml(tmp_path / "calibration.yaml"))
    np.testing.assert_allclose(back.T_base_lidar, cal.T_base_lidar)
    np.testing.assert_allclose(back.cam_left.K, K)
    np.testing.assert_allclose(back.T_sensor("lidar", "base") @ back.T_base_lidar, np.eye(4), atol=1e-12)
    assert back.stereo_baseline_m == 0.12
