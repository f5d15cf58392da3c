import subprocess
import sys

import numpy as np
import pytest

from t2a_model import pose as P


def _random_pose(rng, shape=()):
    p = rng.normal(size=shape + (8, 3))
    p[..., 1:, :] /= np.linalg.norm(p[..., 1:, :], axis=-1, keepdims=True)
    return p.reshape(shape + (24,))


@pytest.mark.parametrize("shape", [(), (32,), (4, 32)])
def test_round_trip_and_shapes(shape):
    rng = np.random.default_rng(0)
    poses = _random_pose(rng, shape)
    joints = P.pose_to_joints(poses)
    assert joints.shape == shape + (8, 3)
    back = P.joints_to_pose(joints)
    assert back.shape == shape + (24,)
    np.testing.assert_allclose(back, poses, atol=1e-9)


def test_bone_lengths_default_and_custom():
    rng = np.random.default_rng(1)
    poses = _random_pose(rng, (10,))
    for lengths in (P.DEFAULT_BONE_LENGTHS, (1, 2, 3, 4, 5, 6, 7)):
        j = P.pose_to_joints(poses, lengths)
        for k, (a, b) in enumerate(P.BONES):
            np.testing.assert_allclose(np.linalg.norm(j[:, b] - j[:, a], axis=-1), lengths[k])
    np.testing.assert_allclose(j[:, 1], poses.reshape(10, 8, 3)[:, 0])  # neck is p1


def test_renormalisation_of_non_unit_bones():
    rng = np.random.default_rng(2)
    poses = _random_pose(rng, (5,)).reshape(5, 8, 3)
    scaled = poses.copy()
    scaled[:, 1:] *= rng.uniform(0.2, 3.0, size=(5, 7, 1))
    n = P.normalize_pose(scaled.reshape(5, 24)).reshape(5, 8, 3)
    np.testing.assert_allclose(np.linalg.norm(n[:, 1:], axis=-1), 1.0)
    np.testing.assert_allclose(n, poses, atol=1e-12)
    zero = np.zeros(24)
    assert np.allclose(np.linalg.norm(P.normalize_pose(zero).reshape(8, 3)[1:], axis=-1), 1.0)


def test_bad_shapes_are_named():
    with pytest.raises(ValueError, match="24"):
        P.pose_to_joints(np.zeros((32, 23)))
    with pytest.raises(ValueError, match="bone_lengths"):
        P.pose_to_joints(np.zeros(24), (1, 2))
    with pytest.raises(ValueError, match="zero length"):
        P.joints_to_pose(np.zeros((8, 3)))


def test_real_data_frame_convention(real_data):
    from t2a_model.data import load_dataset

    ds = load_dataset(real_data)
    joints = P.pose_to_joints(ds.actions())
    mean = joints.reshape(-1, 8, 3).mean(axis=0)
    names = P.JOINT_NAMES
    assert mean[names.index("head"), 2] > mean[names.index("neck"), 2]  # z up
    assert mean[names.index("right_shoulder"), 1] < 0 < mean[names.index("left_shoulder"), 1]  # y left
    assert mean[names.index("right_wrist"), 0] > mean[names.index("right_elbow"), 0]  # x forward


def test_pose_module_does_not_import_torch():
    code = "import sys, t2a_model.pose, t2a_model.data; assert 'torch' not in sys.modules, 'torch imported'"
    subprocess.run([sys.executable, "-c", code], check=True)
