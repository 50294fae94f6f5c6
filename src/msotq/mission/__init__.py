"""The closed loop: `Mission` wires the stages (`build_stack`) and steps them on the simulator's
clock; `run_mission` runs one and writes its report (`msotq.eval.report`)."""

from msotq.eval.machine import code_version
from msotq.eval.report import RunReport, anchor_yaw_translation
from msotq.mission.loop import Mission
from msotq.mission.run import run_mission, write_outputs
from msotq.mission.stack import Stack, build_stack, mission_planning_config

__all__ = ["Mission", "RunReport", "Stack", "anchor_yaw_translation", "build_stack", "code_version",
           "mission_planning_config", "run_mission", "write_outputs"]
