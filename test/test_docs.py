"""
The docs stay true to the code, and the package keeps its layers.

docs/ pages: the node parameter tables are generated from the nodes' ParameterSpecs
(cdpr_dq.nodes.docs_tables), every relative link of the README and the pages leads to a file,
the operations table names functions that exist, and the README's library example runs.
Layers, lowest first: the compiled kernel (cdpr_dq/kernel), the core (cdpr_dq/algebra, model,
estimation, motion, bags and the top-level modules), then the ROS nodes and the command line,
then the benchmarks; nothing imports from a layer above its own, and the core never loads
rclpy.
"""

import ast
import importlib
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / 'cdpr_dq'
PAGES = sorted((ROOT / 'docs').glob('*.md'))


def test_every_node_page_has_its_generated_parameter_table():
    pytest.importorskip('rclpy', reason='the node modules need rclpy')
    from cdpr_dq.nodes.docs_tables import BLOCK, TABLES, synced
    documented = set()
    for page in PAGES:
        text = page.read_text()
        documented |= {match.group(2) for match in BLOCK.finditer(text)}
        assert synced(text) == text, (
            f'{page.name}: parameter table out of date; run '
            f'python -m cdpr_dq.nodes.docs_tables docs/*.md')
    assert documented == set(TABLES)


@pytest.mark.parametrize('page', [ROOT / 'README.md', *PAGES], ids=lambda path: path.name)
def test_relative_links_lead_to_files(page):
    for target in re.findall(r'\]\(([^)#\s]+)(?:#[^)]*)?\)', page.read_text()):
        if '://' in target:
            continue
        assert (page.parent / target).exists(), f'{page.name}: broken link {target}'


def test_the_operations_table_names_functions_that_exist():
    text = (ROOT / 'docs' / 'algorithms.md').read_text()
    table = text.split('## Operations at a glance', 1)[1].split('\n## ', 1)[0]
    rows = [line for line in table.splitlines() if line.startswith('| ') and '`' in line]
    assert len(rows) >= 20
    for row in rows:
        names = re.findall(r'`([\w.]+)`', row.rsplit('|', 2)[1])
        module = None
        for name in names:
            if '.' in name:
                path, _, function = name.rpartition('.')
                module = importlib.import_module(f'cdpr_dq.{path}')
            else:
                function = name
            assert module is not None and hasattr(module, function), f'{name} in: {row}'


def test_the_readme_library_example_runs(capsys):
    text = (ROOT / 'README.md').read_text()
    (example,) = re.findall(r'```python\n(.*?)```', text, flags=re.DOTALL)
    exec(compile(example, 'README.md', 'exec'), {})
    printed = capsys.readouterr().out
    assert '[0.3 -0.2 1.2]' in printed.replace('  ', ' ') or '0.3' in printed


def _core_modules():
    modules = []
    for path in PACKAGE.rglob('*.py'):
        parts = path.relative_to(ROOT).with_suffix('').parts
        if len(parts) > 2 and parts[1] in ('nodes', 'cli', 'bench'):
            continue
        modules.append('.'.join(parts[:-1] if parts[-1] == '__init__' else parts))
    return sorted(modules)


def test_the_core_imports_no_rclpy(subprocess_env):
    code = ('import importlib, sys\n'
            f'for name in {_core_modules()!r}:\n'
            '    importlib.import_module(name)\n'
            'print(sorted(m for m in sys.modules if m.split(".")[0] in '
            '("rclpy", "rosidl_runtime_py", "rclpy_message_converter")))\n')
    result = subprocess.run([sys.executable, '-c', code], env=subprocess_env, cwd=ROOT,
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().splitlines()[-1] == '[]'


def _layer(module: str) -> int:
    parts = module.split('.')
    if parts[0] != 'cdpr_dq' or len(parts) == 1:
        return 1
    if module == 'cdpr_dq.cli.bench':
        # The benchmarks' own subcommand, which the CLI loads by name like every subcommand.
        return 3
    return {'kernel': 0, 'nodes': 2, 'cli': 2, 'bench': 3}.get(parts[1], 1)


def _imports(path: Path) -> set:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module)
        elif isinstance(node, ast.ImportFrom) and node.level > 0:
            base = '.'.join(path.relative_to(ROOT).with_suffix('').parts[:-node.level])
            names.add(f'{base}.{node.module}' if node.module else base)
    return {name for name in names if name.startswith('cdpr_dq')}


@pytest.mark.parametrize('path', sorted(PACKAGE.rglob('*.py')),
                         ids=lambda path: str(path.relative_to(PACKAGE)))
def test_no_module_imports_from_a_layer_above_its_own(path):
    module = '.'.join(path.relative_to(ROOT).with_suffix('').parts)
    above = sorted(name for name in _imports(path) if _layer(name) > _layer(module))
    assert not above, f'{module} (layer {_layer(module)}) imports {above}'


def test_nodes_and_command_line_keep_apart():
    # Same layer, different jobs: the nodes never reach into the command line.
    for path in (PACKAGE / 'nodes').glob('*.py'):
        assert not any(name.startswith('cdpr_dq.cli') for name in _imports(path)), path.name


@pytest.mark.parametrize('old', ['cdpr_dq.dualquat', 'cdpr_dq.estimator', 'cdpr_dq.bag'])
def test_old_module_paths_give_the_moved_module_with_a_warning(old):
    from cdpr_dq.moved import MOVED
    sys.modules.pop(old, None)
    with pytest.warns(DeprecationWarning, match=f'{old} is now {MOVED[old]}'):
        module = importlib.import_module(old)
    assert module is importlib.import_module(MOVED[old])


def test_every_moved_path_names_an_existing_module():
    from cdpr_dq.moved import MOVED
    for new in MOVED.values():
        assert (ROOT / (new.replace('.', '/') + '.py')).is_file(), new
