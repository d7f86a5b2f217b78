"""One-line errors for bad options and inputs of the ``cdpr-dq`` subcommands, never tracebacks."""

import argparse

import numpy as np
import pytest
import yaml

from cdpr_dq.bags import cdr, mcap_writer
from cdpr_dq.cli import main
from cdpr_dq.cli.arguments import integer, number

WAYPOINTS = {'waypoints': [{'time': 0.0, 'position': [0.0, 0.0, 1.2]},
                           {'time': 1.0, 'position': [0.1, 0.0, 1.2]}]}


def test_number_and_integer_accept_only_their_range():
    closed, half_open, count = number(0.0, 2.0), number(0.0, 2.0, low_open=True), integer(0, 9)
    assert closed('0') == 0.0 and closed('2') == 2.0 and half_open('1e-300') == 1e-300
    assert count('0') == 0 and count('9') == 9
    for parse, text in ((closed, '-1e-300'), (closed, 'nan'), (closed, 'inf'), (closed, 'x'),
                        (half_open, '0'), (closed, '2.0000001'), (count, '-1'), (count, '10'),
                        (count, '1.5'), (count, '9' * 5000)):
        with pytest.raises(argparse.ArgumentTypeError, match=r'must be a.* in [\[(]0, [29]]'):
            parse(text)


def usage_error(argv, capsys):
    """Return the last stderr line of a cdpr-dq usage error (exit 2)."""
    with pytest.raises(SystemExit) as exited:
        main(argv)
    assert exited.value.code == 2
    return capsys.readouterr().err.strip().splitlines()[-1]


def test_out_of_range_options_are_usage_errors_naming_the_option(tmp_path, capsys):
    files = ['--params', 'robot.yaml', '--waypoints', 'wp.yaml', '--output', str(tmp_path / 'o')]
    cases = [
        (['replay', 'in', '--output', 'o', '--params', 'p', '--cable-length-stddev', '1e300'],
         "argument --cable-length-stddev: must be a number in [1e-09, 1], got '1e300'"),
        (['simulate', *files, '--rate', '1e7'],
         "argument --rate: must be a number in (0, 10000], got '1e7'"),
        (['simulate', *files, '--seed', '-1'], "argument --seed: must be an integer in [0, "),
        (['simulate', *files, '--noise', '2'], 'argument --noise: must be a number in [0, 1]'),
        (['demo', '--duration', '1e300'], 'argument --duration: must be a number in (0, 1e+06]'),
        (['demo', '--rate', '0'], 'argument --rate: must be a number in (0, 10000]'),
    ]
    for argv, reason in cases:
        assert reason in usage_error(argv, capsys), argv
    assert list(tmp_path.iterdir()) == []


def simulate(tmp_path, config_dir, document, extra=()):
    """Run ``cdpr-dq simulate`` on a waypoint document; return (code, stderr lines)."""
    waypoints = tmp_path / 'wp.yaml'
    waypoints.write_text(yaml.safe_dump(document))
    code = main(['simulate', '--params', str(config_dir / 'lab_frame.yaml'), '--waypoints',
                 str(waypoints), '--output', str(tmp_path / 'out'), *extra])
    return code


@pytest.mark.filterwarnings('error')
@pytest.mark.parametrize('times, extra, reason', [
    ([0.0, 1e300], [], 'waypoint 1: time: 1e+300 s is beyond the sane magnitude 1e+06 s'),
    ([0.0, 1e-300], [], 'waypoint 1: time: 1e-300 s is not at least 1e-06 s after the previous'),
    ([0.0, 300.0], ['--rate', '10000'], '--rate: 10000 Hz over 300 s gives 3e+06 samples, '
                                        'more than the 2000000 one run holds'),
])
def test_simulate_refuses_unusable_waypoint_times_with_one_line(
        tmp_path, config_dir, capsys, times, extra, reason):
    entries = WAYPOINTS['waypoints']
    document = {'waypoints': [dict(entry, time=t) for entry, t in zip(entries, times)]}
    assert simulate(tmp_path, config_dir, document, extra) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and reason in lines[0], lines
    assert sorted(p.name for p in tmp_path.iterdir()) == ['wp.yaml']


def test_the_cli_refuses_unknown_robot_keys(tmp_path, config_dir, capsys):
    document = yaml.safe_load((config_dir / 'lab_frame.yaml').read_text())
    document['/**']['ros__parameters']['workspace_mins'] = [0.0, 0.0, 0.0]
    robot = tmp_path / 'robot.yaml'
    robot.write_text(yaml.safe_dump(document))
    waypoints = tmp_path / 'wp.yaml'
    waypoints.write_text(yaml.safe_dump(WAYPOINTS))
    for argv in (['simulate', '--waypoints', str(waypoints)], ['replay', str(tmp_path)]):
        assert main([*argv, '--params', str(robot), '--output', str(tmp_path / 'out')]) == 2
        lines = capsys.readouterr().err.strip().splitlines()
        assert lines == [f"cdpr-dq: error: {robot}: 'workspace_mins': unknown parameter (no "
                         'cdpr_dq node reads it)']


def test_report_on_other_fk_stats_fields_is_one_line(tmp_path, capsys):
    path = tmp_path / 'bag'
    stamps = np.arange(1, 4, dtype=np.int64) * cdr.NS
    values = np.tile([1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0], (3, 1))
    with mcap_writer.BagWriter(path) as writer:
        pose = writer.add_topic('/pose', cdr.POSE_STAMPED)
        stats = writer.add_topic('/fk_stats', cdr.JOINT_STATE)
        writer.write_blocks([
            mcap_writer.Block(pose, np.arange(3), stamps, cdr.serialize_fixed(
                cdr.fixed_layout(['world'], 7), stamps, values)),
            mcap_writer.Block(stats, np.arange(3), stamps, cdr.serialize_joint_states(
                ('error', 'steps'), stamps, np.ones((3, 2))))])
    assert main(['report', str(path), '--plot', str(tmp_path / 'r.png')]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 1 and "/fk_stats has the fields (('error', 'steps'),), not " \
        'residual_rms, iterations' in lines[0], lines
    assert sorted(p.name for p in tmp_path.iterdir()) == ['bag']


def test_bench_robot_option_takes_a_shipped_name_or_a_file(repo_root, tmp_path):
    """`--robot cogiro`, `--robot cogiro.yaml` and a path are one robot; a bad one says why."""
    from cdpr_dq.bench.robots import robot_named
    from cdpr_dq.cli.errors import CliError
    path = repo_root / 'config' / 'cogiro.yaml'
    robots = [robot_named('cogiro'), robot_named('cogiro.yaml'), robot_named(str(path))]
    for robot in robots:
        np.testing.assert_array_equal(robot.frame_anchors, robots[0].frame_anchors)
    with pytest.raises(CliError, match=r"--robots no_such_robot: .*no_such_robot\.yaml"):
        robot_named('no_such_robot', '--robots')
    bad = tmp_path / 'bad.yaml'
    bad.write_text(path.read_text().replace('cable_names:', 'cable_nmes:'))
    with pytest.raises(CliError, match=r'--robot .*bad\.yaml'):
        robot_named(str(bad))
