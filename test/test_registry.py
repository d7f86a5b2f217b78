"""
The ``cdpr-dq`` dispatcher, the ``bench`` topic registry and the results report.

Fake subcommand and topic modules are put in ``sys.modules`` so that the dispatch rules are
tested on their own; the registered real modules are checked against the registry contract.
"""

import argparse
import importlib
import json
import math
import re
import subprocess
import sys
import types

import numpy as np
import pytest
from hypothesis import given, strategies as st

import cdpr_dq.cli as cli
import cdpr_dq.cli.bench as bench
from cdpr_dq.bench.report import format_results, format_value, print_results, to_json
from cdpr_dq.cli.errors import CliError


def _fake_subcommand(monkeypatch, name: str, func) -> None:
    module = types.ModuleType(f'cdpr_dq.cli.{name}')

    def register(subparsers):
        parser = subparsers.add_parser(name)
        parser.add_argument('--value', default='x')
        parser.set_defaults(func=func)

    module.register = register
    monkeypatch.setitem(sys.modules, module.__name__, module)
    monkeypatch.setattr(cli, 'SUBCOMMANDS', cli.SUBCOMMANDS + (name,))


def _fake_topic(monkeypatch, name: str, results: dict, calls: list) -> None:
    module = types.ModuleType(f'cdpr_dq.bench.{name}')
    module.__doc__ = f'Fake topic {name}.'

    def add_arguments(parser):
        parser.add_argument('--size', type=int, default=3)

    def run(args):
        calls.append((name, args.size, args.json))
        return results

    module.add_arguments, module.run = add_arguments, run
    monkeypatch.setitem(sys.modules, module.__name__, module)
    monkeypatch.setattr(bench, 'TOPICS', bench.TOPICS + (name,))


def test_func_return_value_is_the_exit_code(monkeypatch):
    _fake_subcommand(monkeypatch, 'fake', lambda args: 7 if args.value == 'y' else 0)
    assert cli.main(['fake']) == 0
    assert cli.main(['fake', '--value', 'y']) == 7


@pytest.mark.parametrize('error, code', [
    (CliError('robot file r.yaml: cable_names missing'), 2),
    (FileNotFoundError(2, 'No such file or directory', 'r.yaml'), 1),
    (ValueError('lengths must be finite'), 1),
    (KeyboardInterrupt(), 130),
])
def test_errors_become_one_line_and_an_exit_code(monkeypatch, capsys, error, code):
    def fail(args):
        raise error

    _fake_subcommand(monkeypatch, 'fake', fail)
    monkeypatch.delenv(cli.DEBUG_VARIABLE, raising=False)
    assert cli.main(['fake']) == code
    captured = capsys.readouterr()
    assert captured.out == ''
    assert captured.err.count('\n') == 1
    assert captured.err.startswith('cdpr-dq: error: ')
    if not isinstance(error, KeyboardInterrupt):
        assert str(error) in captured.err


def test_debug_variable_shows_the_traceback(monkeypatch):
    def fail(args):
        raise ValueError('boom')

    _fake_subcommand(monkeypatch, 'fake', fail)
    monkeypatch.setenv(cli.DEBUG_VARIABLE, '1')
    with pytest.raises(ValueError, match='boom'):
        cli.main(['fake'])


def test_programming_errors_are_not_hidden(monkeypatch):
    def fail(args):
        raise TypeError('a bug')

    _fake_subcommand(monkeypatch, 'fake', fail)
    with pytest.raises(TypeError):
        cli.main(['fake'])


def test_usage_errors_exit_2():
    with pytest.raises(SystemExit) as raised:
        cli.main([])
    assert raised.value.code == 2
    with pytest.raises(SystemExit) as raised:
        cli.main(['no-such-command'])
    assert raised.value.code == 2


@pytest.mark.parametrize('name', cli.SUBCOMMANDS)
def test_registered_subcommands_follow_the_contract(name, capsys):
    module = importlib.import_module(f'cdpr_dq.cli.{name}')
    subparsers = argparse.ArgumentParser().add_subparsers()
    module.register(subparsers)
    assert name in subparsers.choices
    with pytest.raises(SystemExit) as raised:
        cli.main([name, '--help'])
    assert raised.value.code == 0
    assert capsys.readouterr().out.startswith('usage: cdpr-dq ' + name)


def test_registered_topics_follow_the_contract():
    for topic in bench.TOPICS:
        module = importlib.import_module(f'cdpr_dq.bench.{topic}')
        assert callable(module.run), topic
        parser = argparse.ArgumentParser(prog=topic)
        module.add_arguments(parser)
        # 'bench all' runs every topic with its defaults, so no topic option may be required.
        parser.parse_args([])
    assert len(set(bench.TOPICS)) == len(bench.TOPICS)
    assert bench.ALL not in bench.TOPICS


def test_bench_topic_prints_json(monkeypatch, capsys):
    calls = []
    results = {'product': [{'case': 'single', 'median_s': 1.5e-6}], 'ratio': 2.0}
    _fake_topic(monkeypatch, 'fake', results, calls)
    assert cli.main(['bench', 'fake', '--json', '--size', '5']) == 0
    assert json.loads(capsys.readouterr().out) == results
    assert calls == [('fake', 5, True)]


def test_bench_topic_prints_a_table(monkeypatch, capsys):
    calls = []
    _fake_topic(monkeypatch, 'fake', {'ratio': 2.0}, calls)
    assert cli.main(['bench', 'fake']) == 0
    assert capsys.readouterr().out.split() == ['ratio', '2']
    assert calls == [('fake', 3, False)]


def test_bench_all_runs_every_topic_with_defaults(monkeypatch, capsys):
    calls = []
    monkeypatch.setattr(bench, 'TOPICS', ())
    _fake_topic(monkeypatch, 'one', {'a': 1}, calls)
    _fake_topic(monkeypatch, 'two', {'b': 2.5}, calls)
    assert cli.main(['bench', 'all', '--json']) == 0
    captured = capsys.readouterr()
    assert json.loads(captured.out) == {'one': {'a': 1}, 'two': {'b': 2.5}}
    assert calls == [('one', 3, True), ('two', 3, True)]
    assert 'running one' in captured.err and 'running two' in captured.err


def test_bench_all_without_topics_is_an_error(monkeypatch, capsys):
    monkeypatch.setattr(bench, 'TOPICS', ())
    assert cli.main(['bench', 'all']) == 2
    assert 'no benchmark topics' in capsys.readouterr().err


def test_unknown_topic_is_a_usage_error_without_traceback(subprocess_env):
    result = subprocess.run([sys.executable, '-m', 'cdpr_dq.cli', 'bench', 'no_such_topic'],
                            env=subprocess_env, capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert 'Traceback' not in result.stderr
    assert "invalid choice: 'no_such_topic'" in result.stderr


def test_json_is_strict_and_plain():
    results = {'nan': float('nan'), 'inf': -math.inf, 'numpy': np.float32(0.5),
               'array': np.arange(3), 'rows': [{'n': np.int64(4)}], 'nested': {'ok': True}}
    assert json.loads(to_json(results)) == {
        'nan': None, 'inf': None, 'numpy': 0.5, 'array': [0, 1, 2], 'rows': [{'n': 4}],
        'nested': {'ok': True}}


def _table_lines(results: dict) -> list:
    lines = format_results(results)
    assert lines[0] == 'rows:'
    assert all(line.startswith('  ') for line in lines[1:])
    return [line[2:] for line in lines[1:]]


rows_strategy = st.lists(
    st.fixed_dictionaries({
        'case': st.text(alphabet='abcxyz_', min_size=1, max_size=12),
        'n': st.integers(0, 10**9),
        'median_s': st.floats(1e-9, 1e3),
    }),
    min_size=1, max_size=6)


@given(rows_strategy)
def test_table_columns_line_up(rows):
    header, rule, *body = _table_lines({'rows': rows})
    assert len(body) == len(rows)
    # The rule marks each column's extent; every cell lies inside its column.
    spans = [match.span() for match in re.finditer('-+', rule)]
    columns = list(rows[0])
    assert len(spans) == len(columns)
    for line, row in zip([header] + body, [dict(zip(columns, columns))] + rows):
        cells = [line[start:end].strip() for start, end in spans]
        assert cells == [format_value(row[key]) for key in columns]


def test_numbers_right_aligned_text_left_aligned():
    header, rule, first, second = _table_lines(
        {'rows': [{'case': 'a', 'n': 1}, {'case': 'longer', 'n': 1000}]})
    assert first.startswith('a ') and first.endswith(' 1')
    assert second.startswith('longer') and second.endswith('1000')


def test_mapping_of_mappings_is_a_table_with_a_name_column():
    lines = format_results({'ratios': {'batched': {'speedup': 12.25}, 'single': {'speedup': 1}}})
    assert [line.split() for line in lines] == [
        ['ratios:'], ['name', 'speedup'], ['-------', '-------'], ['batched', '12.25'],
        ['single', '1']]


def test_print_results_writes_to_the_stream(capsys):
    print_results({'calls_per_s': 5.0e6, 'topic': 'algebra'}, as_json=False)
    assert capsys.readouterr().out == 'calls_per_s  5e+06\ntopic        algebra\n'
