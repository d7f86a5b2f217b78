"""
Build cdpr_dq with colcon in a temporary workspace and check what ``ros2 run`` would find.

``ros2 run cdpr_dq <exe>`` asks ament_index for the package prefix on ``AMENT_PREFIX_PATH`` and
runs ``<prefix>/lib/cdpr_dq/<exe>``; nodes then read their parameter files from
``share/cdpr_dq``.  These tests check exactly those look-ups on a fresh colcon install, and
what ``ros2 launch cdpr_dq <file>`` needs: the launch files in ``share/cdpr_dq/launch``, the
executables and parameter files they name, and the demo's three nodes started from the install
as its launch file starts them.  Running the launch files themselves needs launch_ros, which is
not on PyPI: those tests run when it imports.
"""

import ast
import configparser
import importlib.util
import os
import shutil
import signal
import stat
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

PACKAGE = 'cdpr_dq'
NODE_EXECUTABLES = ('fk_node', 'trajectory_node', 'sim_node')
COMMAND = 'cdpr-dq'
# Checkout content that is not part of the package source; copying it would only slow the build.
NOT_SOURCE = ('.git', '.venv', 'build', 'install', 'log', '__pycache__', '*.egg-info', '*.so',
              '.pytest_cache', '.hypothesis', 'out')
COLCON_TIMEOUT_S = 300
LAUNCH_FILES = ('demo.launch.py', 'fk.launch.py')
HAS_LAUNCH_ROS = importlib.util.find_spec('launch_ros') is not None
NO_LAUNCH_ROS = 'launch_ros is not importable (not on PyPI; it comes with a ROS 2 install)'


def _colcon() -> str:
    beside_python = Path(sys.executable).with_name('colcon')
    if beside_python.is_file():
        return str(beside_python)
    found = shutil.which('colcon')
    if found is None:
        pytest.fail('colcon is not installed: pip install colcon-common-extensions '
                    "(part of the 'test' extra)")
    return found


def _config_files(repo_root: Path) -> list:
    config = repo_root / 'config'
    return sorted(str(path.relative_to(config)) for pattern in ('*.yaml', '*.rviz')
                  for path in config.rglob(pattern))


def _colcon_build(repo_root: Path, workspace: Path, *options: str, env=None) -> Path:
    """Build a copy of the checkout in ``workspace``; return the package's install prefix."""
    shutil.copytree(repo_root, workspace / 'src' / PACKAGE,
                    ignore=shutil.ignore_patterns(*NOT_SOURCE))
    command = [_colcon(), '--log-base', str(workspace / 'log'), 'build',
               '--base-paths', str(workspace / 'src'),
               '--build-base', str(workspace / 'build'),
               '--install-base', str(workspace / 'install'),
               '--event-handlers', 'console_direct+', *options]
    result = subprocess.run(command, cwd=workspace, capture_output=True, text=True,
                            timeout=COLCON_TIMEOUT_S, env=env)
    assert result.returncode == 0, (
        f'colcon build failed ({result.returncode}):\n{result.stdout}\n{result.stderr}')
    assert f'Finished <<< {PACKAGE}' in result.stdout, result.stdout
    return workspace / 'install' / PACKAGE


def _run_sourced(install_prefix: Path, code: str) -> subprocess.CompletedProcess:
    """Run Python ``code`` in bash after ``source install/setup.bash``, as a ROS user would."""
    bash = shutil.which('bash')
    assert bash is not None, 'bash is needed to source install/setup.bash'
    script = f'source {install_prefix.parent / "setup.bash"} && "$0" -c "$1"'
    env = {key: value for key, value in os.environ.items()
           if key not in ('AMENT_PREFIX_PATH', 'PYTHONPATH', 'COLCON_PREFIX_PATH')}
    return subprocess.run([bash, '-c', script, sys.executable, code], env=env, cwd='/',
                          capture_output=True, text=True, timeout=60)


@pytest.fixture(scope='module')
def install_prefix(repo_root: Path, tmp_path_factory) -> Path:
    """Return ``install/cdpr_dq`` of a colcon build of a copy of the checkout."""
    return _colcon_build(repo_root, tmp_path_factory.mktemp('colcon_ws'))


@pytest.fixture
def ament_prefix(install_prefix: Path, monkeypatch) -> Path:
    """Put only the fresh install on ``AMENT_PREFIX_PATH``, as sourcing its setup.bash would."""
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(install_prefix))
    return install_prefix


def test_package_prefix_is_found(ament_prefix: Path):
    from ament_index_python.packages import get_package_prefix, get_packages_with_prefixes
    assert Path(get_package_prefix(PACKAGE)) == ament_prefix
    assert get_packages_with_prefixes() == {PACKAGE: str(ament_prefix)}


@pytest.mark.parametrize('executable', NODE_EXECUTABLES + (COMMAND,))
def test_executable_is_installed_under_lib(ament_prefix: Path, executable: str):
    from ament_index_python.packages import get_package_prefix
    path = Path(get_package_prefix(PACKAGE)) / 'lib' / PACKAGE / executable
    assert path.is_file(), f'{path} missing; installed: {os.listdir(path.parent)}'
    assert os.access(path, os.X_OK) and path.stat().st_mode & stat.S_IXUSR


def test_manifest_and_config_files_are_shared(ament_prefix: Path, repo_root: Path):
    from ament_index_python.packages import get_package_share_directory
    share = Path(get_package_share_directory(PACKAGE))
    assert share == ament_prefix / 'share' / PACKAGE
    assert (share / 'package.xml').read_bytes() == (repo_root / 'package.xml').read_bytes()
    shipped = _config_files(repo_root)
    installed = sorted(str(path.relative_to(share / 'config')) for pattern in ('*.yaml', '*.rviz')
                       for path in (share / 'config').rglob(pattern))
    assert installed == shipped
    for name in shipped:
        assert (share / 'config' / name).read_bytes() == (repo_root / 'config' / name).read_bytes()


def test_resources_find_config_in_installed_share(ament_prefix: Path, repo_root: Path):
    # Run the installed copy (not the checkout) so that only the ament share dir can answer.
    site = next(ament_prefix.glob('lib/python3*/site-packages'))
    code = ('import sys, cdpr_dq.resources as r; '
            'print(r.__file__); print(*r.config_dirs(), sep="\\n")')
    env = dict(os.environ, AMENT_PREFIX_PATH=str(ament_prefix), PYTHONPATH=str(site))
    result = subprocess.run([sys.executable, '-c', code], env=env, cwd=ament_prefix,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    module_file, *directories = result.stdout.split()
    assert Path(module_file).is_relative_to(site)
    assert directories == [str(ament_prefix / 'share' / PACKAGE / 'config')]


def test_installed_command_runs(ament_prefix: Path):
    site = next(ament_prefix.glob('lib/python3*/site-packages'))
    env = dict(os.environ, AMENT_PREFIX_PATH=str(ament_prefix), PYTHONPATH=str(site))
    result = subprocess.run([str(ament_prefix / 'lib' / PACKAGE / COMMAND), '--version'],
                            env=env, cwd=ament_prefix, capture_output=True, text=True,
                            timeout=60)
    assert result.returncode == 0, result.stderr
    from cdpr_dq import __version__
    assert result.stdout.split() == [COMMAND, __version__]


def test_entry_points_name_existing_functions(ament_prefix: Path):
    """Each installed executable's ``module:function`` resolves (what the script will call)."""
    site = next(ament_prefix.glob('lib/python3*/site-packages'))
    entry_points = configparser.ConfigParser()
    entry_points.read(next(site.glob(f'{PACKAGE}-*/entry_points.txt')))
    scripts = dict(entry_points['console_scripts'])
    assert set(scripts) == set(NODE_EXECUTABLES + (COMMAND,))
    code = ('import importlib, sys\n'
            'for target in sys.argv[1:]:\n'
            '    module, function = target.split(":")\n'
            '    assert callable(getattr(importlib.import_module(module), function)), target\n')
    env = dict(os.environ, AMENT_PREFIX_PATH=str(ament_prefix), PYTHONPATH=str(site))
    missing = []
    for name, target in sorted(scripts.items()):
        result = subprocess.run([sys.executable, '-c', code, target], env=env, cwd=ament_prefix,
                                capture_output=True, text=True, timeout=60)
        if result.returncode != 0:
            missing.append(f'{name} = {target}: {result.stderr.strip().splitlines()[-1]}')
    assert not missing, 'console scripts that cannot start:\n' + '\n'.join(missing)


def test_sourcing_setup_bash_makes_the_install_usable(install_prefix: Path):
    """What the README's ``source install/setup.bash`` gives: the package on both paths."""
    result = _run_sourced(install_prefix, SOURCED_CHECK)
    assert result.returncode == 0, result.stderr
    prefix, module_file = result.stdout.split()
    assert Path(prefix) == install_prefix
    assert Path(module_file).is_relative_to(install_prefix)


SOURCED_CHECK = ('import cdpr_dq; from ament_index_python.packages import get_package_prefix; '
                 'print(get_package_prefix("cdpr_dq")); print(cdpr_dq.__file__)')
KERNEL_CHECK = ('from cdpr_dq.kernel import aot; status, module = aot.compiled_status(); '
                'print(status); print(getattr(module, "__file__", "-"))')


def test_colcon_build_compiles_the_kernel_ahead_of_time(install_prefix: Path):
    """The installed package has the per-message kernel compiled from its own sources."""
    result = _run_sourced(install_prefix, KERNEL_CHECK)
    assert result.returncode == 0, result.stderr
    status, module_file = result.stdout.splitlines()
    assert status == 'compiled'
    assert Path(module_file).is_relative_to(install_prefix)


def test_symlink_install(repo_root: Path, tmp_path: Path):
    """``colcon build --symlink-install``: same look-ups, files linked to the build copy."""
    # Without the kernel compiled ahead of time (CDPR_DQ_AOT=0): a minute less, and the
    # switch tested.
    prefix = _colcon_build(repo_root, tmp_path, '--symlink-install',
                           env=dict(os.environ, CDPR_DQ_AOT='0'))
    for executable in NODE_EXECUTABLES + (COMMAND,):
        assert os.access(prefix / 'lib' / PACKAGE / executable, os.X_OK), executable
    share = prefix / 'share' / PACKAGE
    assert (share / 'package.xml').read_bytes() == (repo_root / 'package.xml').read_bytes()
    for name in _config_files(repo_root):
        assert (share / 'config' / name).read_bytes() == (repo_root / 'config' / name).read_bytes()
    result = _run_sourced(prefix, SOURCED_CHECK)
    assert result.returncode == 0, result.stderr
    found_prefix, module_file = result.stdout.split()
    assert Path(found_prefix) == prefix
    assert Path(module_file).resolve().is_relative_to(tmp_path / 'src' / PACKAGE)
    result = _run_sourced(prefix, KERNEL_CHECK)
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines() == ['not built', '-']


def _launch_nodes(path: Path) -> list:
    """Return (package, executable, name, parameter file names) of each Node(...) in a file."""
    nodes = []
    for call in ast.walk(ast.parse(path.read_text())):
        if isinstance(call, ast.Call) and getattr(call.func, 'id', None) == 'Node':
            keywords = {keyword.arg: keyword.value for keyword in call.keywords}
            files = [item.args[0].value for item in getattr(keywords.get('parameters'), 'elts', [])
                     if isinstance(item, ast.Call)]
            nodes.append((keywords['package'].value, keywords['executable'].value,
                          keywords['name'].value, files))
    return nodes


def _named_files(path: Path) -> set:
    """Return every config file name (a word ending .yaml or .rviz) a launch file holds."""
    return {node.value for node in ast.walk(ast.parse(path.read_text()))
            if isinstance(node, ast.Constant) and isinstance(node.value, str)
            and node.value.endswith(('.yaml', '.rviz')) and not any(map(str.isspace, node.value))}


def test_launch_files_are_installed_under_share(ament_prefix: Path, repo_root: Path):
    launch = ament_prefix / 'share' / PACKAGE / 'launch'
    assert sorted(path.name for path in launch.iterdir()) == sorted(LAUNCH_FILES)
    for name in LAUNCH_FILES:
        assert (launch / name).read_bytes() == (repo_root / 'launch' / name).read_bytes()


@pytest.mark.parametrize('name,executables,files', [
    ('fk.launch.py', ['fk_node'], {'lab_frame.yaml'}),
    ('demo.launch.py', ['trajectory_node', 'sim_node', 'fk_node', 'rviz2'],
     {'lab_frame.yaml', 'trajectory_node.yaml', 'sim_node.yaml', 'cdpr.rviz'}),
])
def test_launch_files_name_what_the_install_has(ament_prefix: Path, name, executables, files):
    path = ament_prefix / 'share' / PACKAGE / 'launch' / name
    nodes = _launch_nodes(path)
    assert [executable for _, executable, _, _ in nodes] == executables
    for package, executable, _, _ in nodes:
        if package == PACKAGE:
            assert os.access(ament_prefix / 'lib' / PACKAGE / executable, os.X_OK), executable
    assert _named_files(path) == files
    for config in files:
        assert (ament_prefix / 'share' / PACKAGE / 'config' / config).is_file(), config


def test_demo_launch_nodes_run_from_the_install(ament_prefix: Path, ros_context):
    """The demo's nodes, started from the install with the launch file's command lines."""
    import rclpy
    from geometry_msgs.msg import PoseStamped
    from nav_msgs.msg import Path as PathMessage
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from visualization_msgs.msg import MarkerArray

    share = ament_prefix / 'share' / PACKAGE
    site = next(ament_prefix.glob('lib/python3*/site-packages'))
    env = dict(os.environ, AMENT_PREFIX_PATH=str(ament_prefix), PYTHONPATH=str(site))
    commands = []
    for package, executable, name, files in _launch_nodes(share / 'launch' / 'demo.launch.py'):
        if package != PACKAGE:
            continue
        # What launch_ros runs for Node(executable, name, parameters=[files]).
        parameters = [arg for f in files for arg in ('--params-file', str(share / 'config' / f))]
        commands.append([str(ament_prefix / 'lib' / PACKAGE / executable), '--ros-args',
                         '-r', f'__node:={name}', *parameters])
    assert len(commands) == 3
    reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    listener = rclpy.create_node('demo_launch_listener', context=ros_context)
    # Bookkeeping is O(1) per message: a listener slower than the three nodes' 250 messages/s
    # would fall ever further behind the truth and match no estimate.
    truth, pending = {}, {}
    matched = []
    namespaces = set()
    planned = []

    def stamp(message) -> tuple:
        return message.header.stamp.sec, message.header.stamp.nanosec

    def on_truth(message) -> None:
        truth[stamp(message)] = message.pose.position
        if stamp(message) in pending:
            matched.append((pending.pop(stamp(message)), message.pose.position))

    def on_pose(message) -> None:
        if stamp(message) in truth:
            matched.append((message.pose.position, truth[stamp(message)]))
        else:
            pending[stamp(message)] = message.pose.position

    listener.create_subscription(PoseStamped, 'true_pose', on_truth, reliable)
    listener.create_subscription(PoseStamped, 'pose', on_pose, reliable)
    listener.create_subscription(
        MarkerArray, 'markers', lambda array: namespaces.update(m.ns for m in array.markers),
        QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    listener.create_subscription(
        PathMessage, 'planned_path', planned.append,
        QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                   durability=DurabilityPolicy.TRANSIENT_LOCAL))
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(listener)

    processes = [subprocess.Popen(command, env=env, cwd=ament_prefix, stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True) for command in commands]
    logs = [[] for _ in processes]
    readers = [threading.Thread(target=lambda p=p, log=log: log.extend(p.stdout), daemon=True)
               for p, log in zip(processes, logs)]
    for reader in readers:
        reader.start()
    try:
        # A fresh install compiles its kernels (numba caches them beside the installed
        # sources) before the nodes subscribe and publish: wait for every node to say so.
        ready = time.monotonic() + 600.0
        while not all(any('compiled kernels ready' in line for line in log) for log in logs):
            assert time.monotonic() < ready, logs
            assert all(process.poll() is None for process in processes), \
                [''.join(log)[-3000:] for log in logs]
            executor.spin_once(timeout_sec=0.1)
        # Discovery of each publisher can take a second or more on a loaded machine.
        deadline = time.monotonic() + 60.0
        expected = {'cables', 'platform', 'true_cables', 'true_platform'}
        while len(matched) < 50 or not planned or not expected <= namespaces:
            assert time.monotonic() < deadline, (len(truth), len(matched), namespaces, planned)
            assert all(process.poll() is None for process in processes), [
                process.communicate()[0] for process in processes if process.poll() is not None]
            executor.spin_once(timeout_sec=0.05)
    finally:
        for process in processes:
            if process.poll() is None:
                process.send_signal(signal.SIGINT)
        for process, reader in zip(processes, readers):
            process.wait(timeout=20)
            reader.join(timeout=5)
        outputs = [''.join(log) for log in logs]
        executor.shutdown()
        listener.destroy_node()
    assert [process.returncode for process in processes] == [0, 0, 0], outputs
    errors = [np.linalg.norm([a.x - b.x, a.y - b.y, a.z - b.z]) for a, b in matched]
    # 0.2 mm length noise (sim_node.yaml): estimates within a few mm of the truth.
    assert max(errors) < 5e-3
    assert len(planned[0].poses) == 200


def _launch(ament_prefix: Path, name: str, arguments: dict, seconds: float) -> str:
    """Run share/cdpr_dq/launch/``name`` with launch's LaunchService; return its output."""
    script = (
        'import sys\n'
        'from launch import LaunchDescription, LaunchService\n'
        'from launch.actions import IncludeLaunchDescription\n'
        'from launch.launch_description_sources import PythonLaunchDescriptionSource\n'
        'service = LaunchService()\n'
        'service.include_launch_description(LaunchDescription([IncludeLaunchDescription(\n'
        '    PythonLaunchDescriptionSource(sys.argv[1]),\n'
        '    launch_arguments=[a.split(":=", 1) for a in sys.argv[2:]])]))\n'
        'sys.exit(service.run())\n')
    prefixes = [str(ament_prefix), *os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)]
    env = dict(os.environ, AMENT_PREFIX_PATH=os.pathsep.join(p for p in prefixes if p),
               PYTHONPATH=os.pathsep.join([str(next(ament_prefix.glob(
                   'lib/python3*/site-packages'))), os.environ.get('PYTHONPATH', '')]))
    process = subprocess.Popen(
        [sys.executable, '-c', script, str(ament_prefix / 'share' / PACKAGE / 'launch' / name),
         *[f'{key}:={value}' for key, value in arguments.items()]],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        time.sleep(seconds)
        process.send_signal(signal.SIGINT)
        output, _ = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
            process.communicate()
    return output


@pytest.mark.skipif(not HAS_LAUNCH_ROS, reason=NO_LAUNCH_ROS)
def test_fk_launch_starts_fk_node_on_the_named_robot(ament_prefix: Path, tmp_path: Path):
    settings = tmp_path / 'settings.yaml'
    settings.write_text('cdpr_fk:\n  ros__parameters:\n    tolerance: 1.0e-9\n')
    output = _launch(ament_prefix, 'fk.launch.py',
                     {'robot': 'cogiro.yaml', 'params': str(settings)}, 8.0)
    assert 'estimating the pose of 8 cables' in output, output
    assert 'Traceback' not in output and 'cannot start' not in output, output


@pytest.mark.skipif(not HAS_LAUNCH_ROS, reason=NO_LAUNCH_ROS)
def test_fk_launch_refuses_a_robot_file_that_does_not_exist(ament_prefix: Path):
    output = _launch(ament_prefix, 'fk.launch.py', {'robot': 'no_such_robot.yaml'}, 5.0)
    assert 'no_such_robot.yaml: no such file' in output, output


@pytest.mark.skipif(not HAS_LAUNCH_ROS, reason=NO_LAUNCH_ROS)
def test_demo_launch_runs_the_three_nodes(ament_prefix: Path):
    output = _launch(ament_prefix, 'demo.launch.py', {}, 10.0)
    for line in ('[cdpr_sim]: simulating 8 cables', '[cdpr_fk]: estimating the pose of 8 cables',
                 '[cdpr_trajectory]: new trajectory from file'):
        assert line in output, output
    assert 'Traceback' not in output, output
