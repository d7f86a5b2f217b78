"""
Shared pytest fixtures and per-session ROS 2 isolation for the cdpr_dq test suite.

Importing this file (pytest does so before any test module) gives this test session its own DDS
domain, derived from the process id, and keeps discovery on the loopback interface, so that
concurrent sessions on one machine do not see each other's nodes and nothing leaves the host.
It must run before rclpy is imported anywhere, which is why it is module-level code.
"""

import os
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parent.parent

# Domain ids 1..100 map to valid default DDS ports; 0 (the default) is left to real robots.
ROS_DOMAIN_ID = os.getpid() % 100 + 1
os.environ['ROS_DOMAIN_ID'] = str(ROS_DOMAIN_ID)
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'
os.environ.pop('ROS_LOCALHOST_ONLY', None)
os.environ.pop('ROS_STATIC_PEERS', None)

try:
    from hypothesis import HealthCheck, settings
except ImportError:
    pass
else:
    # Two shared cores make wall-clock deadlines meaningless; correctness is what is tested.
    settings.register_profile(
        'cdpr_dq', deadline=None, suppress_health_check=[HealthCheck.too_slow])
    settings.load_profile(os.environ.get('HYPOTHESIS_PROFILE', 'cdpr_dq'))


@pytest.fixture(scope='session')
def repo_root() -> Path:
    """Return the checkout's top directory (where package.xml lives)."""
    return REPO_ROOT


@pytest.fixture(scope='session')
def config_dir(repo_root: Path) -> Path:
    """Return the checkout's ``config/`` directory."""
    return repo_root / 'config'


@pytest.fixture(scope='session')
def ros_domain_id() -> int:
    """Return the DDS domain id this test session uses (also in ``os.environ``)."""
    return ROS_DOMAIN_ID


@pytest.fixture
def subprocess_env(repo_root: Path) -> dict:
    """
    Return an environment for child processes (nodes, ``cdpr-dq``) of this test session.

    It carries this session's ROS domain and puts the checkout first on ``PYTHONPATH`` so that
    children import the code under test even when the package is not installed.
    """
    env = dict(os.environ)
    env['PYTHONPATH'] = os.pathsep.join(
        [str(repo_root)] + [p for p in env.get('PYTHONPATH', '').split(os.pathsep) if p])
    env['PYTHONUNBUFFERED'] = '1'
    return env


@pytest.fixture(scope='session')
def python_executable() -> str:
    """Return the interpreter running the tests, for launching child Python processes."""
    return sys.executable


@pytest.fixture(scope='module')
def ros_context():
    """Return an rclpy context of its own for one test module (the nodes and testers share it)."""
    import rclpy
    context = rclpy.Context()
    rclpy.init(args=[], context=context)
    yield context
    rclpy.try_shutdown(context=context)
