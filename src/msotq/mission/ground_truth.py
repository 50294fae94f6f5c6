"""Ground truth the loop logs beside its estimates, for evaluation alone: the A1's contacts
with obstacles and with the target, and whether the camera could see the target."""

from __future__ import annotations

import numpy as np
import pybullet as pb

from msotq.sim.fault_injection import TargetHider
from msotq.sim.simulation import Simulation


class GroundTruthMonitor:
    """Counts contact episodes (one per onset) and tells the target's true visibility."""

    def __init__(self, sim: Simulation, hider: TargetHider, max_range_m: float) -> None:
        self.sim, self.hider, self.max_range_m = sim, hider, max_range_m
        self.obstacle_ids = frozenset(sim.bodies.wall_ids + sim.bodies.block_ids)
        self._wall_ids = frozenset(sim.bodies.wall_ids)
        self.collisions = 0
        self.target_contacts = 0  # the A1 touching the target: not an obstacle, but unsafe
        self._collision_prev = False
        self._target_contact_prev = False

    def contacts(self, t_s: float, planner_mode: str, events: list[dict]) -> bool:
        """Whether the A1 touches an obstacle now; a new episode's event goes to `events`."""
        sim = self.sim
        contacts = pb.getContactPoints(bodyA=sim.a1.body_id, physicsClientId=sim.client)
        hits = [c for c in contacts if c[2] in self.obstacle_ids]
        hit = bool(hits)
        if hit and not self._collision_prev:
            self.collisions += 1
            # Which part of the A1 touched what, in which mode: a foot clipping a wall in a turn
            # is not the body walking into it.
            links = sorted({self._a1_link_name(c[3]) for c in hits})
            kinds = sorted({"wall" if c[2] in self._wall_ids else "block" for c in hits})
            events.append({"t_s": t_s, "event": "collision", "a1_links": links, "obstacles": kinds,
                           "planner_mode": planner_mode})
        self._collision_prev = hit
        touch = any(c[2] == sim.husky.body_id for c in contacts)
        if touch and not self._target_contact_prev:
            self.target_contacts += 1
            events.append({"t_s": t_s, "event": "target contact"})
        self._target_contact_prev = touch
        return hit

    def target_visible(self) -> bool:
        """The target is in the camera's view, within range and not occluded (a ray from the
        camera reaches it)."""
        sim = self.sim
        gt = sim.ground_truth()
        if self.hider.hidden:
            return False
        T_cam = gt.T_world_cam_rgbd
        p_cam = np.linalg.inv(T_cam) @ np.append(gt.T_world_target[:3, 3] + [0, 0, 0.15], 1.0)
        if p_cam[2] <= 0.3:
            return False
        info = sim.rgbd.info
        u = info.fx * p_cam[0] / p_cam[2] + info.cx
        v = info.fy * p_cam[1] / p_cam[2] + info.cy
        if not (0 <= u < info.width and 0 <= v < info.height) or p_cam[2] > self.max_range_m:
            return False
        hit = pb.rayTest(T_cam[:3, 3].tolist(), (gt.T_world_target[:3, 3] + [0, 0, 0.15]).tolist(),
                         physicsClientId=sim.client)[0]
        return hit[0] == sim.husky.body_id

    def _a1_link_name(self, link_index: int) -> str:
        if link_index < 0:
            return "trunk"
        return pb.getJointInfo(self.sim.a1.body_id, link_index, physicsClientId=self.sim.client)[12].decode()
