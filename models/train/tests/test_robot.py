import numpy as np
import pytest

from deft_train.robot import RobotError, load_robot


def test_reads_panda_urdf(robot):
    assert robot.name == "panda"
    assert robot.joint_names == tuple(f"panda_joint{i}" for i in range(1, 8))
    assert robot.n_joints == 7 and robot.embodiment_dim == 28 and robot.channels == 14
    # joint 4 and 6 have asymmetric ranges; joints 5-7 are faster: the parser must keep per-joint values
    assert robot.q_lo[3] < robot.q_hi[3] < 0
    assert robot.q_lo[5] < 0 < robot.q_hi[5] and robot.q_hi[5] > 3.0
    assert robot.qd_max[4:].min() > robot.qd_max[:4].max()
    assert np.all(robot.q_hi > robot.q_lo)


URDF = """<?xml version="1.0"?>
<robot name="r">
  <joint name="a" type="revolute"><parent link="l0"/><child link="l1"/>{limit}</joint>
  <joint name="f" type="fixed"><parent link="l1"/><child link="l2"/></joint>
</robot>"""


def test_missing_file(tmp_path):
    with pytest.raises(RobotError, match="not found"):
        load_robot(tmp_path / "nope.urdf")


@pytest.mark.parametrize("limit,msg", [
    ("", "missing <limit>"),
    ('<limit lower="-1" upper="1"/>', "no 'velocity'"),
    ('<limit lower="1" upper="-1" velocity="1"/>', "lower 1.0 >= upper"),
    ('<limit lower="x" upper="1" velocity="1"/>', "lower='x' is not a number"),
])
def test_bad_limits_named(tmp_path, limit, msg):
    p = tmp_path / "r.urdf"
    p.write_text(URDF.format(limit=limit))
    with pytest.raises(RobotError, match=msg):
        load_robot(p, expected_joints=1)


def test_joint_count_checked(tmp_path):
    p = tmp_path / "r.urdf"
    p.write_text(URDF.format(limit='<limit lower="-1" upper="1" velocity="2"/>'))
    r = load_robot(p, expected_joints=1)
    assert r.joint_names == ("a",) and r.qd_max.tolist() == [2.0]
    with pytest.raises(RobotError, match="expected 7"):
        load_robot(p)
