"""``cdpr-dq simulate`` and the simulation core (cdpr_dq.motion.simulation)."""

from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings, strategies as st

from cdpr_dq.algebra import dualquat as dq

from cdpr_dq.bags import reader as bag
from cdpr_dq.cli import main
from cdpr_dq.model.robot import CableRobot
from cdpr_dq.motion.simulation import KinematicFollower, SimulatedRobot, simulate_trajectory
from cdpr_dq.motion.trajectory import Trajectory
from cdpr_dq.motion.waypoints import make_waypoints


@pytest.fixture(scope='module')
def robot(request):
    """Return the lab robot."""
    return CableRobot.from_yaml(Path(request.config.rootpath) / 'config' / 'lab_frame.yaml')


def trajectory():
    """Return a 1 s trajectory with a rotation."""
    return Trajectory(make_waypoints([0.0, 1.0], [[1, 0, 0, 0], [0.98, 0, 0, 0.2]],
                                     [[0.0, 0.0, 1.2], [0.3, -0.2, 1.4]]))


def test_noise_free_measurements_are_the_inverse_kinematics(robot):
    run = simulate_trajectory(robot, trajectory(), 50.0, seed=1)
    assert len(run.stamps_ns) == 51
    np.testing.assert_array_equal(np.diff(run.stamps_ns), 20_000_000)
    np.testing.assert_allclose(run.lengths, robot.lengths(run.poses), atol=1e-15)
    # Length rates against central finite differences of the lengths along the trajectory.
    step = 1e-6
    times = np.linspace(0.1, 0.9, 9)
    ahead = robot.lengths(trajectory().pose(times + step))
    behind = robot.lengths(trajectory().pose(times - step))
    rates = simulate_trajectory(robot, Trajectory(trajectory().waypoints), 50.0).velocities
    np.testing.assert_allclose(rates[5:46:5], (ahead - behind) / (2 * step), atol=1e-6)


def test_noise_has_the_requested_spread(robot):
    clean = simulate_trajectory(robot, trajectory(), 2000.0, seed=3)
    noisy = simulate_trajectory(robot, trajectory(), 2000.0, 0.001, 0.01, seed=3)
    assert np.std(noisy.lengths - clean.lengths) == pytest.approx(0.001, rel=0.05)
    assert np.std(noisy.velocities - clean.velocities) == pytest.approx(0.01, rel=0.05)
    again = simulate_trajectory(robot, trajectory(), 2000.0, 0.001, 0.01, seed=3)
    np.testing.assert_array_equal(noisy.lengths, again.lengths)


@settings(max_examples=30)
@given(st.floats(0.001, 0.5), st.floats(0.001, 0.1),
       st.lists(st.floats(-0.3, 0.3), min_size=6, max_size=6))
def test_follower_moves_the_lag_fraction_along_the_screw(tau, dt, screw):
    start = dq.from_quaternion_translation([1.0, 0, 0, 0], [0.0, 0.0, 1.2])
    setpoint = dq.multiply(start, dq.exp(np.array(screw)))
    pose, twist = KinematicFollower(tau).step(start, setpoint, dt)
    fraction = 1 - np.exp(-dt / tau)
    expected = dq.multiply(start, dq.power(dq.multiply(dq.conjugate(start), setpoint),
                                           fraction))
    assert min(np.abs(pose - expected).max(), np.abs(pose + expected).max()) < 1e-9
    # Integrating the constant body twist over dt lands on the new pose (eq. 24).
    assert np.abs(dq.multiply(start, dq.exp(dt * twist)) - pose).max() < 1e-9
    exact, _ = KinematicFollower(0.0).step(start, setpoint, dt)
    assert np.abs(exact - setpoint).max() < 1e-9


def test_simulated_robot_reports_its_true_lengths(robot):
    start = dq.from_quaternion_translation([1.0, 0, 0, 0], [0.0, 0.0, 1.2])
    sim = SimulatedRobot(robot, start, KinematicFollower(0.05))
    target = dq.from_quaternion_translation([1.0, 0, 0, 0], [0.1, 0.0, 1.2])
    sim.set_setpoint(target)
    for _ in range(200):
        sim.step(0.01)
    lengths, rates, _ = sim.measure()
    np.testing.assert_allclose(lengths, robot.lengths(target), atol=1e-9)
    assert np.abs(rates).max() < 1e-6
    with pytest.raises(ValueError, match='setpoint'):
        sim.set_setpoint(np.full(8, np.nan))


def test_simulate_command_writes_the_truth_and_refuses_bad_input(robot, tmp_path, capsys,
                                                                 request):
    params = Path(request.config.rootpath) / 'config' / 'lab_frame.yaml'
    waypoints = tmp_path / 'wp.yaml'
    waypoints.write_text(yaml.safe_dump({'waypoints': [
        {'time': 0.0, 'position': [0.0, 0.0, 1.2]}, {'time': 0.5, 'position': [0.1, 0, 1.2]}]}))
    out = tmp_path / 'sim'
    args = ['simulate', '--params', str(params), '--waypoints', str(waypoints),
            '--output', str(out), '--rate', '20', '--noise', '0']
    assert main(args) == 0
    states = bag.read_joint_states(out)
    assert states.names == (robot.cable_names,)
    from cdpr_dq.cli.report import read_poses
    truth = read_poses(out, '/true_pose')
    np.testing.assert_array_equal(truth.stamps, states.stamps)
    poses = dq.from_quaternion_translation(truth.quaternions, truth.positions)
    np.testing.assert_allclose(states.positions[:, :8], robot.lengths(poses), atol=1e-12)
    capsys.readouterr()
    for bad, reason in ((['--rate', '-1'], '--rate'), (['--noise', 'nan'], '--noise')):
        with pytest.raises(SystemExit) as exited:
            main(args[:-4] + bad + ['--output', str(tmp_path / 'x')])
        assert exited.value.code == 2 and reason in capsys.readouterr().err
    assert main(args) == 2
    assert 'exists' in capsys.readouterr().err
    missing = ['simulate', '--params', str(tmp_path / 'none.yaml'), '--waypoints',
               str(waypoints), '--output', str(tmp_path / 'y')]
    assert main(missing) == 2
    assert 'no such robot parameter file' in capsys.readouterr().err
    (tmp_path / 'bad.yaml').write_text('waypoints: [{time: 0}]')
    assert main(['simulate', '--params', str(params), '--waypoints', str(tmp_path / 'bad.yaml'),
                 '--output', str(tmp_path / 'z')]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ['bad.yaml', 'sim', 'wp.yaml']
