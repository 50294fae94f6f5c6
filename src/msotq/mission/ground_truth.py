"""Ground truth the loop logs beside its estimates, for evaluation alone: the A1's contacts, falls
and clearances at every physics tick, and whether the camera could see the target."""

from __future__ import annotations

import time

import numpy as np
import pybullet as pb

from msotq.config.mission import MissionConfig
from msotq.eval.safety import OBSTACLE, PEDESTRIAN, TARGET, SafetyTally, fallen
from msotq.sim.fault_injection import TargetHider
from msotq.sim.simulation import Simulation, SimStep

# Farther than any A1 link reaches from the base origin, m: the box that preselects bodies for clearances.
A1_REACH_M = 0.7


class GroundTruthMonitor:
    """Counts contact episodes per category (one collision per onset), falls and the least clearances,
    tick by tick into `tally`; and tells the target's true visibility."""

    def __init__(self, sim: Simulation, hider: TargetHider, max_range_m: float, mission: MissionConfig) -> None:
        self.sim, self.hider, self.max_range_m = sim, hider, max_range_m
        self.mission = mission
        b, kinds = sim.bodies, sim.actors.body_kinds
        self._category: dict[int, str] = {i: OBSTACLE for i in b.wall_ids + b.block_ids}
        self._category.update(kinds)
        self._category[sim.husky.body_id] = TARGET
        self._wall_ids = frozenset(b.wall_ids)
        self._static_ids = frozenset(b.wall_ids + b.block_ids)
        self._people_ids = frozenset(i for i, k in kinds.items() if k == PEDESTRIAN)
        phys_hz = sim.cfg.physics_rate_hz
        self._clearance_every = max(1, round(phys_hz / mission.clearance_rate_hz))
        self.tally = SafetyTally(sim.dt_s, phys_hz / self._clearance_every, mission.clearance_range_m,
                                 bool(self._people_ids), fall_recovery_s=mission.fall_recovery_s)
        self._touched_since_log = False

    def tick(self, s: SimStep, planner_mode: str, events: list[dict]) -> None:
        """Check the physics step `s` just took; a new episode's event goes to `events`."""
        cpu0 = time.thread_time()  # this thread's: the detector's thread runs meanwhile
        sim, tally = self.sim, self.tally
        by_category: dict[str, list] = {}
        for c in pb.getContactPoints(bodyA=sim.a1.body_id, physicsClientId=sim.client):
            category = self._category.get(c[2])
            if category is not None:
                by_category.setdefault(category, []).append(c)
        for category, counter in tally.contacts.items():
            hits = by_category.get(category)
            if counter.update(bool(hits)):
                events.append(self._contact_event(s.t_s, category, hits, planner_mode))
        self._touched_since_log |= OBSTACLE in by_category
        m = self.mission
        if tally.falls.update(fallen(s.gt.T_world_base, m.fall_tilt_rad, m.fall_trunk_height_m)):
            events.append({"t_s": s.t_s, "event": "fall (ground truth)", "planner_mode": planner_mode})
        if s.tick % self._clearance_every == 0:
            self._clearances(s.gt.T_world_base[:3, 3])
        tally.cpu_s += time.thread_time() - cpu0

    def in_collision_since_log(self) -> bool:
        """Whether the A1 touched a wall or block at any tick since the last call."""
        touched, self._touched_since_log = self._touched_since_log, False
        return touched

    def _clearances(self, p_base: np.ndarray) -> None:
        """The least distance from the A1 to static obstacles and to people, within the range:
        the broadphase preselects the bodies near the base, `getClosestPoints` measures them."""
        sim, tally = self.sim, self.tally
        cap = tally.clearance_range_m
        r = A1_REACH_M + cap
        near = pb.getOverlappingObjects((p_base - r).tolist(), (p_base + r).tolist(), physicsClientId=sim.client) or ()
        ids = {body for body, _ in near}
        for group, attr in ((self._static_ids, "min_clearance_static_m"), (self._people_ids, "min_clearance_people_m")):
            for body in ids & group:
                for c in pb.getClosestPoints(sim.a1.body_id, body, cap, physicsClientId=sim.client):
                    setattr(tally, attr, min(getattr(tally, attr), max(float(c[8]), 0.0)))

    def _contact_event(self, t_s: float, category: str, hits: list, planner_mode: str) -> dict:
        # Which part of the A1 touched what, in which mode: a foot clipping a wall in a turn is not
        # the body walking into it.
        links = sorted({self._a1_link_name(c[3]) for c in hits})
        if category == TARGET:
            return {"t_s": t_s, "event": "target contact", "a1_links": links, "planner_mode": planner_mode}
        if category == OBSTACLE:
            kinds = sorted({"wall" if c[2] in self._wall_ids else "block" for c in hits})
        else:
            kinds = [category]
        return {"t_s": t_s, "event": "collision", "a1_links": links, "obstacles": kinds, "planner_mode": planner_mode}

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
