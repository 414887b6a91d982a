"""The generated URDF: PyBullet and pytorch-kinematics load it and agree with Arm.fk."""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pybullet as pb
import pytest
import pytorch_kinematics as pk
import torch
from _dh_reference import BASE_IN_WORLD, racket_pose

from ttrl.kinematics import Arm

ARM = Arm.default()
LIM = ARM.position_limits


def random_q(n: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return LIM[:, 0] + torch.rand(n, 6, generator=g, dtype=torch.float64) * (LIM[:, 1] - LIM[:, 0])


@pytest.fixture(scope="module")
def urdf_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("urdf") / "arm.urdf"
    path.write_text(ARM.urdf())
    return path


@pytest.fixture
def bullet() -> Iterator[int]:
    cid = pb.connect(pb.DIRECT)
    yield cid
    pb.disconnect(cid)


def test_urdf_structure() -> None:
    root = ET.fromstring(ARM.urdf())
    links = [link.get("name") for link in root.findall("link")]
    assert links == ["base_link", *(f"link_{i}" for i in range(1, 7)), "racket"]
    joints = root.findall("joint")
    revolute = [j for j in joints if j.get("type") == "revolute"]
    assert [j.get("name") for j in revolute] == list(ARM.joint_names)
    for i, j in enumerate(revolute):
        lim = j.find("limit")
        assert float(lim.get("lower")) == pytest.approx(LIM[i, 0].item(), abs=1e-12)
        assert float(lim.get("upper")) == pytest.approx(LIM[i, 1].item(), abs=1e-12)
        assert float(lim.get("velocity")) == pytest.approx(ARM.velocity_limits[i].item(), abs=1e-12)
    # Paper, Sec. IV-B: 180, 180, 220, 220, 200, 200 deg/s.
    np.testing.assert_allclose(
        ARM.velocity_limits.numpy(), np.radians([180, 180, 220, 220, 200, 200])
    )
    racket = root.find("link[@name='racket']")
    cyl = racket.find("collision/geometry/cylinder")
    assert float(cyl.get("radius")) == pytest.approx(ARM.racket_radius)
    for link in root.findall("link"):  # every link has collision geometry and inertia
        assert link.find("collision") is not None and link.find("inertial") is not None


def test_pybullet_racket_pose_matches_fk(bullet: int, urdf_file: Path) -> None:
    body = pb.loadURDF(
        str(urdf_file),
        basePosition=BASE_IN_WORLD.tolist(),
        useFixedBase=True,
        physicsClientId=bullet,
    )
    names = [
        pb.getJointInfo(body, j, physicsClientId=bullet)[1].decode()
        for j in range(pb.getNumJoints(body, physicsClientId=bullet))
    ]
    assert names == [*ARM.joint_names, "racket_joint"]
    revolute = [pb.getJointInfo(body, j, physicsClientId=bullet) for j in range(6)]
    for j, info in enumerate(revolute):
        assert info[2] == pb.JOINT_REVOLUTE
        assert info[8] == pytest.approx(LIM[j, 0].item()) and info[9] == pytest.approx(
            LIM[j, 1].item()
        )
    racket_link = 6
    q = random_q(25, 0)
    pos_fk, rot_fk = ARM.fk_world(q)
    pts_fk = ARM.link_points(q) + torch.from_numpy(BASE_IN_WORLD)
    for i, qi in enumerate(q.tolist()):
        for j, v in enumerate(qi):
            pb.resetJointState(body, j, v, physicsClientId=bullet)
        state = pb.getLinkState(
            body, racket_link, computeForwardKinematics=True, physicsClientId=bullet
        )
        pos, quat = np.array(state[4]), state[5]  # URDF link frame, not the inertial frame
        rot = np.array(pb.getMatrixFromQuaternion(quat)).reshape(3, 3)
        # PyBullet rounds parts of its link-state path to float32: compare to 1e-6.
        np.testing.assert_allclose(pos, pos_fk[i].numpy(), atol=1e-6)
        np.testing.assert_allclose(rot, rot_fk[i].numpy(), atol=1e-6)
        # Link j's frame origin is DH frame j-1's origin (joint j's axis point).
        for link in range(1, 6):
            origin = pb.getLinkState(
                body, link, computeForwardKinematics=True, physicsClientId=bullet
            )[4]
            np.testing.assert_allclose(origin, pts_fk[i, link - 1].numpy(), atol=1e-6)


def test_pybullet_racket_disc_is_on_the_racket_face(bullet: int, urdf_file: Path) -> None:
    # The disc: a ray along the racket normal through the centre hits the racket link.
    body = pb.loadURDF(
        str(urdf_file),
        basePosition=BASE_IN_WORLD.tolist(),
        useFixedBase=True,
        physicsClientId=bullet,
    )
    for j, v in enumerate(ARM.home.tolist()):
        pb.resetJointState(body, j, v, physicsClientId=bullet)
    pos, rot = ARM.fk_world(ARM.home)
    n = rot[:, 2].numpy()
    start, end = pos.numpy() + 0.3 * n, pos.numpy() - 0.001 * n
    hit = pb.rayTest(start.tolist(), end.tolist(), physicsClientId=bullet)[0]
    assert hit[0] == body and hit[1] == 6
    # The front face is half the thickness in front of the centre (plus Bullet's 1 mm
    # collision margin on convex shapes).
    np.testing.assert_allclose(hit[3], pos.numpy() + 0.5 * ARM.racket_thickness * n, atol=1.5e-3)
    # Off the rim the ray misses the racket.
    side = rot[:, 0].numpy() * (ARM.racket_radius + 0.01)
    miss = pb.rayTest((start + side).tolist(), (end + side).tolist(), physicsClientId=bullet)[0]
    assert miss[1] != 6


def test_pytorch_kinematics_loads_the_same_urdf() -> None:
    chain = pk.build_serial_chain_from_urdf(ARM.urdf(), "racket")
    assert chain.get_joint_parameter_names() == list(ARM.joint_names)
    q = random_q(100, 1)
    mat = chain.forward_kinematics(q.float()).get_matrix()
    pos, rot = ARM.fk(q)
    np.testing.assert_allclose(mat[:, :3, 3].numpy(), pos.numpy(), atol=2e-6)  # float32 parse
    np.testing.assert_allclose(mat[:, :3, :3].numpy(), rot.numpy(), atol=2e-6)
    ref = np.stack([racket_pose(qi) for qi in q.numpy()])
    np.testing.assert_allclose(mat[:, :3, 3].numpy(), ref[:, :3, 3], atol=2e-6)
    lo, hi = chain.get_joint_limits()
    np.testing.assert_allclose(lo, LIM[:, 0].numpy(), atol=1e-6)
    np.testing.assert_allclose(hi, LIM[:, 1].numpy(), atol=1e-6)


def test_hand_built_chain_is_float64_exact() -> None:
    # The chain Arm.fk uses keeps float64 (the URDF path would be ~1e-8 m off).
    chain = ARM.chain()
    assert chain.dtype == torch.float64
    q = random_q(50, 2)
    mat = chain.forward_kinematics(q).get_matrix()
    ref = np.stack([racket_pose(qi) for qi in q.numpy()])
    np.testing.assert_allclose(mat.numpy(), ref, atol=1e-12)
    assert math.isclose(float(mat[0, 3, 3]), 1.0)
