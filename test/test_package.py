"""
Build cdpr_dq with colcon in a temporary workspace and check what ``ros2 run`` would find.

``ros2 run cdpr_dq <exe>`` asks ament_index for the package prefix on ``AMENT_PREFIX_PATH`` and
runs ``<prefix>/lib/cdpr_dq/<exe>``; nodes then read their parameter files from
``share/cdpr_dq``.  These tests check exactly those look-ups on a fresh colcon install.
"""

import configparser
import os
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = 'cdpr_dq'
NODE_EXECUTABLES = ('fk_node', 'trajectory_node', 'sim_node')
COMMAND = 'cdpr-dq'
# Checkout content that is not part of the package source; copying it would only slow the build.
NOT_SOURCE = ('.git', '.venv', 'build', 'install', 'log', '__pycache__', '*.egg-info',
              '.pytest_cache', '.hypothesis', 'out')
COLCON_TIMEOUT_S = 300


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
    return sorted(str(path.relative_to(config)) for path in config.rglob('*.yaml'))


def _colcon_build(repo_root: Path, workspace: Path, *options: str) -> Path:
    """Build a copy of the checkout in ``workspace``; return the package's install prefix."""
    shutil.copytree(repo_root, workspace / 'src' / PACKAGE,
                    ignore=shutil.ignore_patterns(*NOT_SOURCE))
    command = [_colcon(), '--log-base', str(workspace / 'log'), 'build',
               '--base-paths', str(workspace / 'src'),
               '--build-base', str(workspace / 'build'),
               '--install-base', str(workspace / 'install'),
               '--event-handlers', 'console_direct+', *options]
    result = subprocess.run(command, cwd=workspace, capture_output=True, text=True,
                            timeout=COLCON_TIMEOUT_S)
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
    installed = sorted(str(path.relative_to(share / 'config'))
                       for path in (share / 'config').rglob('*.yaml'))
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


def test_symlink_install(repo_root: Path, tmp_path: Path):
    """``colcon build --symlink-install``: same look-ups, files linked to the build copy."""
    prefix = _colcon_build(repo_root, tmp_path, '--symlink-install')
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
