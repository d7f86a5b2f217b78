"""
Outputs appear whole or not at all: signals, a full disk and concurrent runs to one output.

In process: an ENOSPC injected into the bag writer's file layer, and two writers to one path.
End to end: ``cdpr-dq simulate``, ``replay`` and ``demo`` as child processes, stopped by SIGTERM
or SIGINT while they write, racing another run to the same output, and writing to a real
64 KiB tmpfs (in a private mount namespace, when this machine permits one).
"""

import builtins
import errno
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from cdpr_dq import staging

from cdpr_dq.bags import cdr, mcap_writer, reader as bag
from cdpr_dq.cli.simulate import write_bag
from cdpr_dq.model.robot import CableRobot
from cdpr_dq.motion.simulation import simulate_trajectory
from cdpr_dq.motion.trajectory import Trajectory
from cdpr_dq.motion.waypoints import parse

WAYPOINTS = {'waypoints': [
    {'time': 0.0, 'position': [0.0, 0.0, 1.2]},
    {'time': 1.0, 'position': [0.3, 0.2, 1.3], 'orientation': {'yaw': 15.0}},
    {'time': 2.0, 'position': [-0.2, 0.1, 1.1]}]}
TIMEOUT_S = 120

PAUSED_CLI = '''
import signal
import sys
import time
from pathlib import Path

from cdpr_dq.bags import mcap_writer
from cdpr_dq.cli import main

# A non-interactive shell starts a command run with "&" with SIGINT ignored, and Python keeps
# an inherited ignore: Ctrl-C's handler, as in a terminal's foreground, so that the SIGINT
# case means the same when the suite itself runs in the background (it hung there for 120 s).
signal.signal(signal.SIGINT, signal.default_int_handler)
release = Path(sys.argv[1])
write_blocks = mcap_writer.BagWriter.write_blocks


def paused(self, blocks):
    """Hold the first write (the staging directory exists) until the test releases it."""
    Path(str(release) + '.paused').touch()
    while not release.exists():
        time.sleep(0.01)
    write_blocks(self, blocks)


mcap_writer.BagWriter.write_blocks = paused
sys.exit(main(sys.argv[2:]))
'''


@pytest.fixture(scope='module')
def robot(config_dir):
    return CableRobot.from_yaml(config_dir / 'lab_frame.yaml')


@pytest.fixture(scope='module')
def inputs(tmp_path_factory, config_dir):
    """Return the robot file, a waypoint file and a simulated bag (outside every test dir)."""
    root = tmp_path_factory.mktemp('inputs')
    waypoints = root / 'wp.yaml'
    waypoints.write_text(yaml.safe_dump(WAYPOINTS))
    params = config_dir / 'lab_frame.yaml'
    robot = CableRobot.from_yaml(params)
    measurements = simulate_trajectory(robot, Trajectory(parse(WAYPOINTS)), 100.0, 2e-4, 1e-3, 3)
    write_bag(root / 'sim', robot.cable_names, measurements)
    return {'params': str(params), 'waypoints': str(waypoints), 'sim': str(root / 'sim')}


def command(name, inputs, output):
    """Return the cdpr-dq arguments of a small ``simulate`` or ``replay`` to ``output``."""
    if name == 'simulate':
        return ['simulate', '--params', inputs['params'], '--waypoints', inputs['waypoints'],
                '--output', str(output), '--rate', '100']
    return ['replay', inputs['sim'], '--params', inputs['params'], '--output', str(output)]


def leftovers(directory):
    return sorted(p.name for p in Path(directory).iterdir() if p.name.startswith('.'))


# -- in process ----------------------------------------------------------------------------------


class FullDisk:
    """
    A binary file that refuses writes beyond ``room`` bytes with ENOSPC, as a full disk does.

    Like io.BufferedWriter, close() then fails too (what is buffered cannot be flushed), after
    closing the file.
    """

    def __init__(self, path, mode, room):
        self.real = builtins.open(path, mode)
        self.room = room
        self.full = False

    def write(self, data):
        if self.real.tell() + len(data) > self.room:
            self.full = True
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self.real.write(data)

    def tell(self):
        return self.real.tell()

    @property
    def closed(self):
        return self.real.closed

    def close(self):
        self.real.close()
        if self.full:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


ROOMS = {'topics': lambda size: 100, 'messages': lambda size: size // 2,
         'summary': lambda size: size - 200}


@pytest.mark.parametrize('room', ROOMS.values(), ids=ROOMS.keys())
def test_a_full_disk_is_one_error_naming_the_bag_and_leaves_nothing(
        tmp_path, monkeypatch, robot, room):
    measurements = simulate_trajectory(robot, Trajectory(parse(WAYPOINTS)), 100.0)
    written = tmp_path / 'complete'
    write_bag(written, robot.cable_names, measurements)
    # 'summary' has room for every message but not for the end records written on exit.
    room = room((written / 'complete_0.mcap').stat().st_size)
    monkeypatch.setattr(mcap_writer, 'open', lambda path, mode: FullDisk(path, mode, room),
                        raising=False)
    out = tmp_path / 'out'
    with pytest.raises(bag.BagError, match=f'^{out}: cannot write the bag: No space left'):
        write_bag(out, robot.cable_names, measurements)
    assert sorted(p.name for p in tmp_path.iterdir()) == ['complete']


@pytest.mark.parametrize('room', ROOMS.values(), ids=ROOMS.keys())
def test_replay_to_a_full_disk_is_one_line_and_leaves_nothing(inputs, tmp_path, monkeypatch,
                                                              capsys, room):
    """Issue 15 item 4 for replay, in process (the tmpfs test needs mount namespaces)."""
    from cdpr_dq.cli import main
    complete = tmp_path / 'complete'
    assert main(command('replay', inputs, complete)) == 0
    size = sum(path.stat().st_size for path in complete.glob('*.mcap'))
    capsys.readouterr()
    room = room(size)
    monkeypatch.setattr(mcap_writer, 'open', lambda path, mode: FullDisk(path, mode, room),
                        raising=False)
    out = tmp_path / 'out'
    assert main(command('replay', inputs, out)) == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        f'cdpr-dq: error: {out}: cannot write the bag: No space left on device']
    assert sorted(p.name for p in tmp_path.iterdir()) == ['complete']


def test_of_two_writers_to_one_path_the_second_to_finish_fails(tmp_path):
    out = tmp_path / 'out'
    first, second = mcap_writer.BagWriter(out), mcap_writer.BagWriter(out)
    with pytest.raises(bag.BagError, match='output exists .another run wrote it'):
        with second:
            second.add_topic('/second', cdr.POSE_STAMPED)
            with first:
                first.add_topic('/first', cdr.POSE_STAMPED)
    with bag.open_reader(out) as reader:
        assert reader.topics.keys() == {'/first'}
    assert sorted(p.name for p in tmp_path.iterdir()) == ['out']


def test_the_target_is_claimed_without_a_race(tmp_path):
    target = tmp_path / 'out'
    for existing in ('directory', 'file'):
        directory = staging.create(target)
        (directory / 'data').write_text('new')
        if existing == 'directory':
            target.mkdir()
        else:
            target.write_text('old')
        with pytest.raises(staging.OutputExistsError, match='output exists'):
            staging.place(directory, target, overwrite=False)
        assert directory.is_dir() and not (target / 'data').exists()
        staging.discard(directory)
        shutil.rmtree(target) if target.is_dir() else target.unlink()
    directory = staging.create(target)
    staging.place(directory, target, overwrite=False)
    assert target.is_dir() and leftovers(tmp_path) == []


# -- end to end ------------------------------------------------------------------------------


def start_paused(args, release, env, cwd):
    """Start cdpr-dq ``args`` in a child whose first bag write waits for ``release``."""
    child = subprocess.Popen([sys.executable, '-c', PAUSED_CLI, str(release), *args], cwd=cwd,
                             env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    marker = Path(str(release) + '.paused')
    deadline = time.monotonic() + TIMEOUT_S
    while not marker.exists():
        assert child.poll() is None, child.communicate()
        assert time.monotonic() < deadline
        time.sleep(0.02)
    return child


@pytest.mark.parametrize('name', ['simulate', 'replay'])
@pytest.mark.parametrize('signum, code, reason', [(signal.SIGTERM, 143, 'terminated'),
                                                  (signal.SIGINT, 130, 'interrupted')],
                         ids=['SIGTERM', 'SIGINT'])
def test_a_signal_while_writing_leaves_nothing(inputs, tmp_path, subprocess_env, name, signum,
                                               code, reason):
    work = tmp_path / 'work'
    work.mkdir()
    child = start_paused(command(name, inputs, work / 'out'), tmp_path / 'release',
                         subprocess_env, tmp_path)
    assert len(leftovers(work)) == 1  # the staging directory, while the write is held
    child.send_signal(signum)
    _, stderr = child.communicate(timeout=TIMEOUT_S)
    assert child.returncode == code, stderr
    assert stderr.strip().splitlines() == [f'cdpr-dq: error: {reason}']
    assert list(work.iterdir()) == []


class _SignalsItselfWhenCollected:
    def __del__(self):
        os.kill(os.getpid(), signal.SIGTERM)
        # The handler runs here, inside the finalizer, whose exception Python only prints.
        time.sleep(0.01)


@pytest.mark.filterwarnings('ignore::pytest.PytestUnraisableExceptionWarning')
def test_a_sigterm_lost_in_a_finalizer_stops_the_next_progress_step():
    from cdpr_dq.cli import termination
    from cdpr_dq.cli.progress import Progress
    previous = signal.signal(signal.SIGTERM, termination.terminate)
    try:
        with Progress(3, 'work') as bar:
            bar.update()
            _SignalsItselfWhenCollected()  # collected at once; the Terminated it raises is lost
            assert signal.getsignal(signal.SIGTERM) == signal.SIG_IGN  # so the handler ran
            with pytest.raises(termination.Terminated):
                bar.update()
    finally:
        signal.signal(signal.SIGTERM, previous)
        termination.forget()
    termination.raise_if_terminated()  # forgotten with the handler


def test_sigterm_stops_the_demo_and_leaves_nothing(tmp_path, subprocess_env):
    child = subprocess.Popen([sys.executable, '-m', 'cdpr_dq.cli', 'demo', '--output-dir',
                              'out', '--duration', '30'], cwd=tmp_path, env=subprocess_env,
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + TIMEOUT_S
    while not leftovers(tmp_path):  # the staging directory exists before the nodes start
        assert child.poll() is None and time.monotonic() < deadline
        time.sleep(0.05)
    time.sleep(1.0)  # into the nodes' spinning
    child.send_signal(signal.SIGTERM)
    _, stderr = child.communicate(timeout=TIMEOUT_S)
    assert child.returncode == 143, stderr
    assert stderr.strip().splitlines()[-1] == 'cdpr-dq: error: terminated'
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize('name', ['simulate', 'replay'])
def test_of_two_concurrent_runs_to_one_output_one_wins(inputs, tmp_path, subprocess_env, name):
    out = tmp_path / 'out'
    held = start_paused(command(name, inputs, out), tmp_path / 'release', subprocess_env,
                        tmp_path)
    other = subprocess.run([sys.executable, '-m', 'cdpr_dq.cli', *command(name, inputs, out)],
                           cwd=tmp_path, env=subprocess_env, capture_output=True, text=True,
                           timeout=TIMEOUT_S)
    assert other.returncode == 0, other.stderr
    written = (out / 'metadata.yaml').read_text()
    (tmp_path / 'release').touch()
    _, stderr = held.communicate(timeout=TIMEOUT_S)
    assert held.returncode == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f'cdpr-dq: error: {out}: output exists')
    assert (out / 'metadata.yaml').read_text() == written
    assert leftovers(tmp_path) == []


def mount_namespaces_permitted():
    unshare = shutil.which('unshare')
    if unshare is None:
        return False
    probe = subprocess.run([unshare, '-rm', 'sh', '-c', 'mount -t tmpfs -o size=64k none /mnt'],
                           capture_output=True)
    return probe.returncode == 0


@pytest.mark.skipif(not mount_namespaces_permitted(),
                    reason='needs unshare(1) and permission to mount a tmpfs in a private '
                           'mount namespace (root or unprivileged user namespaces)')
@pytest.mark.parametrize('name', ['simulate', 'replay'])
def test_a_full_tmpfs_is_one_error_and_leaves_nothing(inputs, tmp_path, subprocess_env, name):
    full = tmp_path / 'full'
    full.mkdir()
    cli = ' '.join([sys.executable, '-m', 'cdpr_dq.cli',
                    *command(name, inputs, full / 'out')])
    script = (f'mount -t tmpfs -o size=64k cdpr_dq_test {full} || exit 99; {cli}; '
              f'echo "exit $?"; ls -A {full}')
    result = subprocess.run([shutil.which('unshare'), '-rm', 'sh', '-c', script], cwd=tmp_path,
                            env=subprocess_env, capture_output=True, text=True,
                            timeout=TIMEOUT_S)
    assert result.stdout.splitlines() == ['exit 2'], (result.stdout, result.stderr)
    assert result.stderr.strip().splitlines() == [
        f'cdpr-dq: error: {full / "out"}: cannot write the bag: No space left on device']
