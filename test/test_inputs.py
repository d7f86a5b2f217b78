"""cdpr_dq.model.inputs (bounded quoting, YAML files) and the sane ranges of the pose inputs."""

import numpy as np
import pytest

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.estimation.estimator import EstimatorSettings
from cdpr_dq.model.inputs import quoted, read_yaml, shortened


def test_quoted_and_shortened_are_bounded_and_keep_short_values():
    assert quoted('abc') == "'abc'" and quoted([1, 2.5]) == '[1, 2.5]'
    assert shortened('abc') == 'abc'
    for value in ('x' * 10 ** 7, list(range(10 ** 6)), [[[[[1]]]]], 10 ** 4000, b'\xff' * 10 ** 6):
        assert len(quoted(value)) < 80
    text = shortened('a' * 40 + 'b' * 40)
    assert len(text) < 70 and text.startswith('a') and text.endswith('b')


@pytest.mark.parametrize('data, reason', [
    (b'a: [1, 2', "invalid YAML: while parsing a flow sequence: expected ',' or ']'"),
    (b'a: \xff\xfe', 'not UTF-8 text (found byte 0xff)'),
    (b'[' * 5000 + b']' * 5000, 'invalid YAML: nested too deeply'),
    (b'a: ' + b'1' * 5000, 'invalid YAML: Exceeds the limit (4300 digits)'),
    (b'a: \x00', 'invalid YAML: unacceptable character'),
])
def test_read_yaml_fails_with_one_line(tmp_path, data, reason):
    path = tmp_path / 'file.yaml'
    path.write_bytes(data)
    with pytest.raises(ValueError) as caught:
        read_yaml(path)
    assert str(caught.value).startswith(reason) and '\n' not in str(caught.value)
    with pytest.raises(ValueError, match='^cannot read file: No such file'):
        read_yaml(tmp_path / 'absent.yaml')


@pytest.mark.filterwarnings('error')
def test_initial_pose_has_a_sane_magnitude_and_huge_quaternions_normalize():
    for position in ([1e300, 0, 0], [0, -2e4, 0]):
        with pytest.raises(ValueError, match='initial_pose: position .* beyond the sane'):
            EstimatorSettings.pose_from_xyz_quaternion(position + [0, 0, 0, 1])
    pose = EstimatorSettings.pose_from_xyz_quaternion([1.0, 2.0, 3.0, 0, 0, 1e155, 1e155])
    half = np.sqrt(0.5)
    np.testing.assert_allclose(pose, dq.from_quaternion_translation(
        np.array([half, 0, 0, half]), np.array([1.0, 2.0, 3.0])), atol=1e-15)
    with pytest.raises(ValueError, match='initial_pose: the quaternion .* is zero'):
        EstimatorSettings.pose_from_xyz_quaternion([0, 0, 0, 1e-12, 0, 0, 0])
