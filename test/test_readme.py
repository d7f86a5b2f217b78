"""
README.md stays true to the code: the quick start runs what CI runs, every command is documented.

The quick start must be exactly two commands, the second being the test command that
``.ci/run`` executes; the ROS workflow must build with colcon and run a node; every node
executable has a row in the README's table; the command-line reference (docs/bags_and_cli.md)
names every registered ``cdpr-dq`` subcommand, and docs/benchmarks.md every benchmark topic.
The README's layout beyond that is free.
"""

import re
from pathlib import Path

import pytest

import cdpr_dq.cli as cli
import cdpr_dq.cli.bench as bench

NODE_EXECUTABLES = ('fk_node', 'trajectory_node', 'sim_node')


def _sections(text: str) -> dict:
    parts = re.split(r'^## (.+)$', text, flags=re.MULTILINE)
    return dict(zip(parts[1::2], parts[2::2]))


def _commands(section: str) -> list:
    return [block.strip() for block in re.findall(r'```bash\n(.*?)```', section, flags=re.DOTALL)]


@pytest.fixture(scope='module')
def readme(repo_root: Path) -> dict:
    """Return the README's second-level sections by title."""
    return _sections((repo_root / 'README.md').read_text())


def test_quick_start_is_two_one_line_commands_on_one_environment(readme: dict):
    commands = _commands(readme['Quick start'])
    assert len(commands) == 2
    assert all('\n' not in command for command in commands)
    setups = [command.rsplit(' && ', 1)[0] for command in commands]
    assert setups[0] == setups[1]
    assert setups[0].startswith('python3.11 -m venv .venv && ')


def test_quick_start_test_command_is_what_ci_runs(readme: dict, repo_root: Path):
    ci = (repo_root / '.ci' / 'run').read_text()
    for step in _commands(readme['Quick start'])[1].split(' && '):
        assert re.search(r'^' + re.escape(step) + r'(\s|$)', ci, flags=re.MULTILINE), (
            f'.ci/run does not run {step!r} as the README does')


def test_quick_start_main_job_is_a_registered_command(readme: dict):
    main_job = _commands(readme['Quick start'])[0].rsplit(' && ', 1)[1].split()
    assert main_job[0] == '.venv/bin/cdpr-dq'
    assert main_job[1] in cli.SUBCOMMANDS
    if main_job[1] == 'bench':
        assert main_job[2] in bench.TOPICS + (bench.ALL,)


@pytest.fixture(scope='module')
def docs(repo_root: Path) -> dict:
    """Return the text of each docs/ page by file name."""
    return {path.name: path.read_text() for path in (repo_root / 'docs').glob('*.md')}


def test_every_subcommand_is_in_the_command_line_reference(docs: dict):
    reference = docs['bags_and_cli.md'].split('## Command line reference', 1)[1]
    missing = [name for name in cli.SUBCOMMANDS if f'`cdpr-dq {name}' not in reference]
    assert not missing, f'docs/bags_and_cli.md "Command line reference" lacks: {missing}'


def test_every_benchmark_topic_is_documented(docs: dict):
    missing = [topic for topic in bench.TOPICS if f'bench {topic}' not in docs['benchmarks.md']]
    assert not missing, f'docs/benchmarks.md lacks the benchmark topics: {missing}'


def test_ros_workflow_builds_runs_and_names_every_node_executable(readme: dict):
    section = readme['ROS workflow']
    assert 'colcon build' in section and 'source install/setup.bash' in section
    assert re.search(r'ros2 run cdpr_dq \w+ --ros-args --params-file \S+', section)
    assert 'ros2 launch cdpr_dq' in section
    missing = [name for name in NODE_EXECUTABLES if f'`{name}`' not in readme['Executables']]
    assert not missing


def test_library_calls_in_the_readme_use_only_keywords_the_functions_take(repo_root: Path):
    """
    Issue 15 item 2: the README described ``estimate_batch(exact=False)`` after it was gone.

    Every ``name(... keyword=...)`` in a Python block of the README or docs/, for the library's
    entry points, must name parameters of the function as it is now.
    """
    import inspect

    from cdpr_dq.estimation.estimator import CableStateEstimator, estimate_batch
    from cdpr_dq.estimation.fk import ForwardKinematics
    functions = {'estimate_batch': estimate_batch, 'process': CableStateEstimator.process,
                 'process_stream': CableStateEstimator.process_stream,
                 'solve': ForwardKinematics.solve, 'solve_batch': ForwardKinematics.solve_batch}
    text = '\n'.join(path.read_text() for path in
                     [repo_root / 'README.md', *sorted((repo_root / 'docs').glob('*.md'))])
    code = '\n'.join(re.findall(r'```python\n(.*?)```', text, flags=re.DOTALL))
    prose = re.findall(r'`([a-z_]+)\(([^`]*)\)`', text)
    calls = re.findall(r'\b([a-z_]+)\(([^()]*)\)', code) + prose
    checked = 0
    for name, arguments in calls:
        if name not in functions:
            continue
        accepted = set(inspect.signature(functions[name]).parameters)
        for keyword in re.findall(r'\b([a-z_]+)=', arguments):
            assert keyword in accepted, f'docs: {name}({keyword}=...) is not a parameter'
        checked += 1
    assert checked >= 3
