"""URDF import through pytorch-kinematics' parser: round trip, fixed-joint merging, clear errors."""

import pytest
import torch
from conftest import random_spatial_chain

import torchdyn_arm as tda

ARM = """
<robot name="arm">
  <link name="base"/>
  <link name="upper">
    <inertial><origin xyz="0 0 0.25" rpy="0 0 0"/><mass value="2.0"/>
      <inertia ixx="0.05" ixy="0" ixz="0" iyy="0.05" iyz="0" izz="0.01"/></inertial>
  </link>
  <link name="sensor">
    <inertial><origin xyz="0.1 0 0" rpy="0 0 0"/><mass value="0.5"/>
      <inertia ixx="0.001" ixy="0" ixz="0" iyy="0.001" iyz="0" izz="0.001"/></inertial>
  </link>
  <link name="fore">
    <inertial><origin xyz="0 0 0.2" rpy="0.3 0 0"/><mass value="1.0"/>
      <inertia ixx="0.02" ixy="0.001" ixz="0" iyy="0.03" iyz="0" izz="0.015"/></inertial>
  </link>
  <link name="hand"/>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="upper"/><origin xyz="0 0 0.1" rpy="0 0 0.5"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="10" velocity="5"/><dynamics damping="0.2"/>
  </joint>
  <joint name="mount" type="fixed">
    <parent link="upper"/><child link="sensor"/><origin xyz="0 0 0.5" rpy="0 0.2 0"/>
  </joint>
  <joint name="elbow" type="continuous">
    <parent link="sensor"/><child link="fore"/><origin xyz="0 0.05 0" rpy="0.1 0 0"/><axis xyz="1 0 0"/>
  </joint>
  <joint name="wrist" type="fixed">
    <parent link="fore"/><child link="hand"/><origin xyz="0 0 0.4" rpy="0 0 0"/>
  </joint>
</robot>
"""


def test_roundtrip_through_urdf_reproduces_the_chain():
    chain = random_spatial_chain(5, seed=3, damping=True)
    back = tda.SpatialChain.from_urdf(tda.to_urdf(chain))
    q, qd = torch.randn(4, 5), torch.randn(4, 5)
    torch.testing.assert_close(back.mass_matrix(q), chain.mass_matrix(q), atol=1e-9, rtol=0)
    torch.testing.assert_close(back.forward_dynamics(q, qd), chain.forward_dynamics(q, qd), atol=1e-8, rtol=0)
    torch.testing.assert_close(back.joint_positions(q), chain.joint_positions(q), atol=1e-9, rtol=0)
    torch.testing.assert_close(back.damping, chain.damping)


def test_fixed_joints_merge_into_parent_and_match_pytorch_kinematics():
    import pytorch_kinematics as pk

    chain = tda.SpatialChain.from_urdf(ARM)
    assert chain.num_dof == 2
    torch.testing.assert_close(chain.mass, torch.tensor([2.5, 1.0]))
    torch.testing.assert_close(chain.damping, torch.tensor([0.2, 0.0]))
    pkc = pk.build_serial_chain_from_urdf(ARM, "hand")
    q = torch.randn(6, 2)
    fk = pkc.forward_kinematics(q.float(), end_only=False)
    joints = chain.joint_positions(q)
    for i, name in enumerate(["upper", "fore", "hand"]):
        torch.testing.assert_close(fk[name].get_matrix()[:, :3, 3].double(), joints[:, i], atol=1e-6, rtol=0)
    # the merged link's COM: (2.0 * [0, 0, 0.25] + 0.5 * (sensor frame + R_y(0.2) [0.1, 0, 0])) / 2.5
    upper_com = chain.forward_kinematics(torch.zeros(2))[0][0]
    import math
    sensor_com = torch.tensor([0.1 * math.cos(0.2), 0.0, 0.5 - 0.1 * math.sin(0.2)])
    expected = (2.0 * torch.tensor([0, 0, 0.25]) + 0.5 * sensor_com) / 2.5
    Rz = tda.quaternion.to_matrix(tda.quaternion.exp(torch.tensor([0, 0, 0.5])))
    torch.testing.assert_close(upper_com, torch.tensor([0, 0, 0.1]) + Rz @ expected)


def test_unsupported_joint_type_is_a_clear_error():
    bad = ARM.replace('name="elbow" type="continuous"', 'name="elbow" type="floating"')
    with pytest.raises(ValueError, match="elbow.*floating"):
        tda.SpatialChain.from_urdf(bad)


def test_missing_link_is_a_clear_error():
    with pytest.raises(ValueError, match="end_link"):
        tda.SpatialChain.from_urdf(ARM, end_link="gripper")
    bad = ARM.replace('<child link="hand"/>', '<child link="claw"/>')
    with pytest.raises(ValueError, match="claw"):
        tda.SpatialChain.from_urdf(bad)


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(ValueError, match="urdf"):
        tda.SpatialChain.from_urdf(str(tmp_path / "nope.urdf"))


def test_from_urdf_file_path(tmp_path):
    p = tmp_path / "arm.urdf"
    p.write_text(ARM)
    assert tda.SpatialChain.from_urdf(str(p), end_link="hand").num_dof == 2
