"""The test session's ROS 2 isolation from conftest.py reaches rclpy and child processes."""

import os
import subprocess
import sys


def test_domain_id_is_a_valid_non_default_domain(ros_domain_id: int):
    assert 1 <= ros_domain_id <= 100
    assert os.environ['ROS_DOMAIN_ID'] == str(ros_domain_id)
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'


def test_rclpy_context_uses_the_session_domain(ros_domain_id: int):
    import rclpy
    from rclpy.context import Context
    context = Context()
    rclpy.init(context=context)
    try:
        assert context.get_domain_id() == ros_domain_id
    finally:
        rclpy.shutdown(context=context)


def test_child_processes_inherit_the_domain(subprocess_env: dict, ros_domain_id: int, repo_root):
    code = 'import os, cdpr_dq; print(os.environ["ROS_DOMAIN_ID"], cdpr_dq.__file__)'
    result = subprocess.run([sys.executable, '-c', code], env=subprocess_env, cwd='/',
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    domain, module_file = result.stdout.split()
    assert domain == str(ros_domain_id)
    assert module_file == str(repo_root / 'cdpr_dq' / '__init__.py')
