"""
``cdpr-dq bench <topic> [--json]``: run one benchmark topic, or ``all`` of them.

Each topic is a module ``cdpr_dq.bench.<topic>`` named in :data:`TOPICS` that defines
``add_arguments(parser) -> None`` (options with defaults only, so that ``all`` can run it) and
``run(args) -> dict`` (medians and ratios against a baseline measured in the same process).
The results are printed by :func:`cdpr_dq.bench.report.print_results`.
"""

import argparse
import importlib
import sys
from types import ModuleType
from typing import Dict

from cdpr_dq.cli.errors import CliError

TOPICS = (
    'algebra',
    'calibrate',
    'dynamics',
    'faults',
    'fk',
    'models',
    'node',
    'replay',
    'startup',
    'trajectory',
)

ALL = 'all'


def _topic_module(name: str) -> ModuleType:
    return importlib.import_module(f'cdpr_dq.bench.{name}')


def _summary(module: ModuleType) -> str:
    doc = (module.__doc__ or '').strip()
    return doc.splitlines()[0] if doc else module.__name__


def _add_json_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument('--json', action='store_true',
                        help='print the results as JSON instead of a table')


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``bench`` subcommand and one sub-subcommand per topic plus ``all``."""
    parser = subparsers.add_parser(
        'bench', help='measure performance (medians, ratios against in-process baselines)',
        description=__doc__.strip().splitlines()[0])
    topics = parser.add_subparsers(dest='topic', metavar='TOPIC', required=True)
    topic_parsers = {}
    for name in TOPICS:
        module = _topic_module(name)
        topic_parser = topics.add_parser(name, help=_summary(module), description=module.__doc__,
                                         formatter_class=argparse.RawDescriptionHelpFormatter)
        _add_json_option(topic_parser)
        module.add_arguments(topic_parser)
        topic_parser.set_defaults(func=_run_one, bench_module=module)
        topic_parsers[name] = topic_parser
    all_parser = topics.add_parser(
        ALL, help='run every topic with its default options: ' + (', '.join(TOPICS) or 'none'))
    _add_json_option(all_parser)
    all_parser.set_defaults(func=_run_all, topic_parsers=topic_parsers)


def _run_one(args: argparse.Namespace) -> int:
    from cdpr_dq.bench.report import print_results
    print_results(args.bench_module.run(args), args.json)
    return 0


def _run_all(args: argparse.Namespace) -> int:
    from cdpr_dq.bench.report import print_results
    if not args.topic_parsers:
        raise CliError('no benchmark topics are registered in cdpr_dq.cli.bench.TOPICS')
    results: Dict[str, dict] = {}
    for name, topic_parser in args.topic_parsers.items():
        print(f'bench: running {name}', file=sys.stderr, flush=True)
        topic_args = topic_parser.parse_args([])
        topic_args.json = args.json
        results[name] = topic_args.bench_module.run(topic_args)
    print_results(results, args.json)
    return 0
