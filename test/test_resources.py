"""cdpr_dq.resources finds config files in a checkout and in an installed ament share directory."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from cdpr_dq import resources


@pytest.fixture
def fake_share(tmp_path: Path, monkeypatch) -> Path:
    """Return ``share/cdpr_dq/config`` of a minimal ament prefix put on ``AMENT_PREFIX_PATH``."""
    prefix = tmp_path / 'prefix'
    (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages').mkdir(parents=True)
    (prefix / 'share' / 'ament_index' / 'resource_index' / 'packages' / 'cdpr_dq').touch()
    config = prefix / 'share' / 'cdpr_dq' / 'config'
    (config / 'waypoints').mkdir(parents=True)
    (config / 'only_installed.yaml').write_text('installed: true\n')
    (config / 'waypoints' / 'loop.yaml').write_text('installed: true\n')
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(prefix))
    return config


def test_checkout_config_dir_is_beside_package_xml(repo_root: Path):
    assert resources.source_config_dir() == repo_root / 'config'
    assert (repo_root / 'package.xml').is_file()


def test_finds_every_shipped_config_file_in_the_checkout(repo_root: Path, monkeypatch):
    monkeypatch.delenv('AMENT_PREFIX_PATH', raising=False)
    shipped = sorted((repo_root / 'config').rglob('*.yaml'))
    assert shipped, 'the package ships no config/*.yaml'
    for path in shipped:
        name = path.relative_to(repo_root / 'config').as_posix()
        assert resources.config_path(name) == path


def test_checkout_comes_before_the_share_dir(repo_root: Path, fake_share: Path):
    assert resources.config_dirs()[0] == repo_root / 'config'
    assert resources.config_dirs()[-1] == fake_share
    shipped = sorted((repo_root / 'config').glob('*.yaml'))
    for path in shipped:
        (fake_share / path.name).write_text('stale copy\n')
        assert resources.config_path(path.name) == path


def test_falls_back_to_the_share_dir(fake_share: Path):
    assert resources.config_path('only_installed.yaml') == fake_share / 'only_installed.yaml'
    assert resources.config_path('waypoints/loop.yaml') == fake_share / 'waypoints' / 'loop.yaml'


def test_share_dir_without_ament_prefix_path_is_not_found(monkeypatch):
    monkeypatch.delenv('AMENT_PREFIX_PATH', raising=False)
    with pytest.raises(FileNotFoundError, match='AMENT_PREFIX_PATH'):
        resources.share_config_dir()


def test_share_dir_of_a_prefix_without_the_package_is_not_found(tmp_path: Path, monkeypatch):
    monkeypatch.setenv('AMENT_PREFIX_PATH', str(tmp_path))
    with pytest.raises(FileNotFoundError, match='cdpr_dq'):
        resources.share_config_dir()


def test_missing_file_names_it_and_the_directories_searched(repo_root: Path, fake_share: Path):
    with pytest.raises(FileNotFoundError) as raised:
        resources.config_path('no_such_robot.yaml')
    message = str(raised.value)
    assert 'no_such_robot.yaml' in message
    assert str(repo_root / 'config') in message and str(fake_share) in message


@pytest.mark.parametrize('name', ['', '/etc/passwd', '../setup.py', 'waypoints/../../setup.py'])
def test_names_outside_config_are_rejected(name: str):
    with pytest.raises(ValueError, match='relative path inside config/'):
        resources.config_path(name)


def test_a_directory_is_not_a_config_file(repo_root: Path, fake_share: Path):
    with pytest.raises(FileNotFoundError):
        resources.config_path('waypoints')


def test_imports_neither_numpy_nor_rclpy(subprocess_env: dict):
    code = ('import sys, cdpr_dq.resources as r; r.config_dirs(); '
            'print(sorted(m for m in ("numpy", "rclpy") if m in sys.modules))')
    result = subprocess.run([sys.executable, '-c', code], env=subprocess_env,
                            capture_output=True, text=True, timeout=60, cwd=os.getcwd())
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == '[]'


def test_a_pip_install_is_found_under_the_interpreter_prefix(tmp_path: Path, monkeypatch):
    """Without AMENT_PREFIX_PATH, the data files pip put under sys.prefix are found."""
    monkeypatch.delenv('AMENT_PREFIX_PATH', raising=False)
    config = tmp_path / 'venv' / 'share' / 'cdpr_dq' / 'config'
    config.mkdir(parents=True)
    (config / 'only_in_prefix.yaml').write_text('installed: true\n')
    monkeypatch.setattr(resources.sys, 'prefix', str(tmp_path / 'venv'))
    assert resources.config_dirs()[-1] == config
    assert resources.config_path('only_in_prefix.yaml') == config / 'only_in_prefix.yaml'
    monkeypatch.setattr(resources.sys, 'prefix', str(tmp_path / 'elsewhere'))
    with pytest.raises(FileNotFoundError, match='no such directory'):
        resources.prefix_config_dir()
