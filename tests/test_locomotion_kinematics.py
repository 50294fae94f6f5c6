"""A1 leg kinematics against pybullet's forward kinematics of the URDF (the foot link's world pose,
the chain's ground truth), and FK∘IK = I.
"""

import numpy as np
import pybullet as pb
import pytest

from msotq.locomotion.kinematics import foot_positions_in_base, leg_inverse_kinematics, leg_jacobians
from msotq.sim.robots import A1_FOOT_LINK_IDS, A1_JOINT_LOWER_RAD, A1_JOINT_UPPER_RAD, load_a1


def _random_joint_angles(rng: np.random.Generator, n: int) -> np.ndarray:
    # Stay inside the joint limits and in the knee-backwards branch the IK returns.
    lo = np.maximum(A1_JOINT_LOWER_RAD.reshape(4, 3), [-0.8, -0.5, -2.6])
    hi = np.minimum(A1_JOINT_UPPER_RAD.reshape(4, 3), [0.8, 2.0, -0.95])
    q = rng.uniform(lo, hi, size=(4 * n, 4, 3))
    # The IK's branch has the foot below the thigh joint (z_leg < 0), where a leg walks;
    # a foot folded up above it has a mirror solution with the same foot position.
    z_leg = -np.cos(q[..., 1]) - np.cos(q[..., 1] + q[..., 2])
    return q[np.all(z_leg < -0.1, axis=1)][:n]


@pytest.fixture(scope="module")
def a1():
    client = pb.connect(pb.DIRECT)
    handle = load_a1(client)
    yield client, handle
    pb.disconnect(client)


def _pybullet_feet_in_base(client: int, body: int, q: np.ndarray) -> np.ndarray:
    from msotq.sim.robots import A1_JOINT_IDS

    for jid, angle in zip(A1_JOINT_IDS, q.reshape(12)):
        pb.resetJointState(body, jid, float(angle), 0.0, physicsClientId=client)
    # The base's reported pose is its inertial frame; the URDF trunk frame is offset from it.
    com_pos, com_orn = pb.getBasePositionAndOrientation(body, physicsClientId=client)
    dyn = pb.getDynamicsInfo(body, -1, physicsClientId=client)
    inv_pos, inv_orn = pb.invertTransform(dyn[3], dyn[4])
    base_pos, base_orn = pb.multiplyTransforms(com_pos, com_orn, inv_pos, inv_orn)
    R = np.array(pb.getMatrixFromQuaternion(base_orn)).reshape(3, 3)
    out = []
    for link in A1_FOOT_LINK_IDS:
        st = pb.getLinkState(body, link, computeForwardKinematics=1, physicsClientId=client)
        out.append(R.T @ (np.array(st[4]) - np.array(base_pos)))
    return np.array(out)


def test_forward_kinematics_matches_pybullet(a1) -> None:
    client, handle = a1
    rng = np.random.default_rng(1)
    for q in _random_joint_angles(rng, 30):
        ref = _pybullet_feet_in_base(client, handle.body_id, q)
        # 1e-6 m: both are exact rigid-body chains; only float rounding separates them.
        np.testing.assert_allclose(foot_positions_in_base(q), ref, atol=1e-6)


def test_ik_inverts_fk() -> None:
    rng = np.random.default_rng(2)
    for q in _random_joint_angles(rng, 200):
        q_back = leg_inverse_kinematics(foot_positions_in_base(q))
        np.testing.assert_allclose(q_back, q, atol=1e-9)
        np.testing.assert_allclose(foot_positions_in_base(q_back), foot_positions_in_base(q), atol=1e-12)


def test_ik_of_unreachable_target_is_finite_and_stretched() -> None:
    far = np.tile([0.0, 0.0, -1.0], (4, 1))
    q = leg_inverse_kinematics(far)
    assert np.all(np.isfinite(q))
    reach = np.linalg.norm(foot_positions_in_base(q) - foot_positions_in_base(np.zeros((4, 3))) * [1, 1, 0], axis=1)
    assert np.all(reach > 0.39)  # nearly fully stretched (0.4 m thigh + calf)


def test_jacobian_matches_finite_differences() -> None:
    rng = np.random.default_rng(3)
    q = _random_joint_angles(rng, 1)[0]
    eps = 1e-6
    num = np.zeros((4, 3, 3))
    for k in range(3):
        dq = np.zeros((4, 3))
        dq[:, k] = eps
        num[:, :, k] = (foot_positions_in_base(q + dq) - foot_positions_in_base(q - dq)) / (2 * eps)
    np.testing.assert_allclose(leg_jacobians(q), num, atol=1e-8)


def test_scalar_hot_path_matches_the_vectorised_kinematics() -> None:
    from msotq.locomotion.kinematics import leg_fk_jacobian, leg_ik

    rng = np.random.default_rng(4)
    for q in _random_joint_angles(rng, 20):
        p_ref, j_ref = foot_positions_in_base(q), leg_jacobians(q)
        for leg in range(4):
            p, jac = leg_fk_jacobian(leg, *q[leg])
            np.testing.assert_allclose(p, p_ref[leg], atol=1e-12)
            np.testing.assert_allclose(np.array(jac), j_ref[leg], atol=1e-12)
            np.testing.assert_allclose(leg_ik(leg, *p), q[leg], atol=1e-9)
