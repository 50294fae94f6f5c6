"""Safety from ground truth at every physics tick: contact episodes per category, falls and the
least clearances, in a tiny PyBullet world through the loop's own monitor (`GroundTruthMonitor.tick`)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pybullet as pb
import pytest

from msotq.config import load_config
from msotq.eval.safety import OBSTACLE, PEDESTRIAN, TARGET, EpisodeCounter, fallen, roll_pitch_rad
from msotq.mission.ground_truth import GroundTruthMonitor

PHYSICS_HZ = 500.0
RADIUS_M = 0.1  # the stand-in A1: a ball


class TinyWorld:
    """A wall, a block, a pedestrian and the target as static boxes, and a free ball as the A1, with
    the attributes of a `Simulation` that the monitor reads."""

    def __init__(self, clearance_rate_hz: float = PHYSICS_HZ) -> None:
        self.client = cl = pb.connect(pb.DIRECT)
        pb.setGravity(0, 0, 0, physicsClientId=cl)
        pb.setTimeStep(1.0 / PHYSICS_HZ, physicsClientId=cl)

        def box(x: float) -> int:
            shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=[0.1, 1.0, 1.0], physicsClientId=cl)
            return pb.createMultiBody(0.0, shape, basePosition=[x, 0.0, 1.0], physicsClientId=cl)

        self.wall, self.block, self.person, self.husky = box(0.0), box(3.0), box(6.0), box(9.0)
        ball = pb.createCollisionShape(pb.GEOM_SPHERE, radius=RADIUS_M, physicsClientId=cl)
        self.a1_id = pb.createMultiBody(1.0, ball, basePosition=[1.5, 0.0, 1.0], physicsClientId=cl)
        self.cfg = SimpleNamespace(physics_rate_hz=PHYSICS_HZ)
        self.dt_s = 1.0 / PHYSICS_HZ
        self.a1, self.husky_h = SimpleNamespace(body_id=self.a1_id), SimpleNamespace(body_id=self.husky)
        self.bodies = SimpleNamespace(wall_ids=(self.wall,), block_ids=(self.block,))
        self.actors = SimpleNamespace(body_kinds={self.person: "pedestrian"})
        sim = SimpleNamespace(client=cl, a1=self.a1, husky=self.husky_h, bodies=self.bodies, actors=self.actors,
                              cfg=self.cfg, dt_s=self.dt_s)
        mission = load_config().mission.model_copy(update={"clearance_rate_hz": clearance_rate_hz})
        self.monitor = GroundTruthMonitor(sim, hider=None, max_range_m=8.0, mission=mission)
        self.events: list[dict] = []
        self.tick = 0

    def step(self, ball_x: float, T_world_base: np.ndarray | None = None) -> None:
        """One physics tick with the ball held at `ball_x`, then the monitor's check of it."""
        pb.resetBasePositionAndOrientation(self.a1_id, [ball_x, 0.0, 1.0], [0, 0, 0, 1], physicsClientId=self.client)
        pb.resetBaseVelocity(self.a1_id, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)
        pb.stepSimulation(physicsClientId=self.client)
        T = np.eye(4) if T_world_base is None else T_world_base
        if T_world_base is None:
            T[:3, 3] = [ball_x, 0.0, 0.3]
        s = SimpleNamespace(tick=self.tick, t_s=self.tick * self.dt_s, gt=SimpleNamespace(T_world_base=T))
        self.monitor.tick(s, "follow", self.events)
        self.tick += 1

    def close(self) -> None:
        pb.disconnect(physicsClientId=self.client)


@pytest.fixture
def world():
    w = TinyWorld()
    yield w
    w.close()


FREE_X = 1.5  # between the wall (0.1 m face) and the block (2.9 m face): 1.3 m clear of both
INTO_WALL_X = 0.15  # the ball overlaps the wall by 0.05 m


def test_a_contact_lasting_one_tick_is_one_collision(world) -> None:
    """2 ms against the wall, at 500 Hz one tick, counts; the log's flag shows it until read."""
    for _ in range(5):
        world.step(FREE_X)
    world.step(INTO_WALL_X)
    for _ in range(5):
        world.step(FREE_X)
    c = world.monitor.tally.contacts
    assert c[OBSTACLE].episodes == 1 and c[OBSTACLE].ticks == 1
    assert world.monitor.tally.collisions == 1
    assert world.monitor.in_collision_since_log() and not world.monitor.in_collision_since_log()
    (event,) = [e for e in world.events if e["event"] == "collision"]
    assert event["obstacles"] == ["wall"] and event["a1_links"] == ["trunk"] and event["planner_mode"] == "follow"
    assert event["t_s"] == pytest.approx(5 / PHYSICS_HZ)


def test_a_long_contact_is_one_episode_and_each_category_counts_apart(world) -> None:
    for x in [INTO_WALL_X] * 50 + [FREE_X] + [INTO_WALL_X] * 3:  # 0.1 s, a gap of one tick, 6 ms
        world.step(x)
    for x in [FREE_X] + [2.85] * 10 + [5.85] * 4 + [8.85] * 7 + [FREE_X]:  # the block, the pedestrian, the target
        world.step(x)
    tally = world.monitor.tally
    assert (tally.contacts[OBSTACLE].episodes, tally.contacts[OBSTACLE].ticks) == (3, 63)
    assert (tally.contacts[PEDESTRIAN].episodes, tally.contacts[PEDESTRIAN].ticks) == (1, 4)
    assert (tally.contacts[TARGET].episodes, tally.contacts[TARGET].ticks) == (1, 7)
    assert tally.collisions == 3  # walls and blocks; the pedestrian and the target apart
    r = tally.report(controller_falls=0, duration_s=world.tick / PHYSICS_HZ)
    assert r["collisions"] == 3 and r["people_collisions"] == 1
    assert r["actor_collisions"] == {"pedestrian": 1, "distractor": 0}
    assert r["target_contacts"] == 1
    assert r["time_in_collision_s"] == pytest.approx(63 / PHYSICS_HZ)
    kinds = [e["obstacles"] for e in world.events if e["event"] == "collision"]
    assert kinds == [["wall"], ["wall"], ["block"], ["pedestrian"]]
    assert [e["event"] for e in world.events][-1] == "target contact"
    assert world.monitor.in_collision_since_log()
    world.step(5.85)  # the pedestrian alone: an actor, not a wall or block, in the log's flag
    assert not world.monitor.in_collision_since_log()


def test_least_clearance_to_static_obstacles_and_people(world) -> None:
    """The ball's surface 0.4 m from the wall, then 0.25 m from the pedestrian: exact distances,
    within the range; a world without people reports None for them."""
    world.step(0.6)
    world.step(5.55)
    r = world.monitor.tally.report(controller_falls=0, duration_s=1.0)
    assert r["min_clearance_static_m"] == pytest.approx(0.4, abs=1e-3)
    assert r["min_clearance_people_m"] == pytest.approx(0.25, abs=1e-3)
    world.step(INTO_WALL_X)  # touching: clearance 0, not the penetration depth
    assert world.monitor.tally.report(0, 1.0)["min_clearance_static_m"] == 0.0
    world.monitor.tally.has_people = False
    assert world.monitor.tally.report(0, 1.0)["min_clearance_people_m"] is None


def test_clearance_beyond_the_range_reports_the_range() -> None:
    w = TinyWorld(clearance_rate_hz=50.0)
    try:
        for _ in range(20):
            w.step(FREE_X)  # 1.3 m from the wall and the block: farther than the 1 m range
        r = w.monitor.tally.report(0, 1.0)
        assert r["min_clearance_static_m"] == r["clearance_range_m"] == 1.0
        assert r["clearance_rate_hz"] == 50.0
    finally:
        w.close()


def _pose(roll_rad: float = 0.0, pitch_rad: float = 0.0, z_m: float = 0.3) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.array(pb.getMatrixFromQuaternion(pb.getQuaternionFromEuler([roll_rad, pitch_rad, 0.4]))).reshape(3, 3)
    T[2, 3] = z_m
    return T


def test_falls_from_ground_truth_pose() -> None:
    assert roll_pitch_rad(_pose(0.3, -0.2)[:3, :3]) == pytest.approx((0.3, -0.2))
    assert not fallen(_pose(0.69, -0.69), 0.7, 0.15)
    assert fallen(_pose(0.71), 0.7, 0.15) and fallen(_pose(pitch_rad=-0.71), 0.7, 0.15)
    assert fallen(_pose(z_m=0.14), 0.7, 0.15) and not fallen(_pose(z_m=0.16), 0.7, 0.15)
    assert fallen(_pose(roll_rad=3.0), 0.7, 0.15)  # on its back


def test_a_fall_episode_is_one_fall(world) -> None:
    """Fallen, briefly past the thresholds again (20 ms), fallen: one fall; upright for the mission's
    `fall_recovery_s` (1 s), then fallen again: the second."""
    poses = [_pose()] * 5 + [_pose(0.9)] * 20 + [_pose(z_m=0.1)] * 5 + [_pose()] * 10 + [_pose(pitch_rad=0.8)] * 3 \
        + [_pose()] * 500 + [_pose(0.9)] * 2
    for T in poses:
        world.step(FREE_X, T)
    assert world.monitor.tally.falls.episodes == 2 and world.monitor.tally.falls.ticks == 30
    assert [e["t_s"] for e in world.events if e["event"] == "fall (ground truth)"] == pytest.approx([0.01, 1.086])
    assert world.monitor.tally.report(controller_falls=1, duration_s=1.0)["controller_falls"] == 1


def test_episode_counter() -> None:
    c = EpisodeCounter()
    onsets = [c.update(x) for x in (False, True, True, False, True, False, False)]
    assert onsets == [False, True, False, False, True, False, False]
    assert (c.episodes, c.ticks) == (2, 3)
