"""
The ``cdpr-dq`` command: one argparse subcommand per module named in :data:`SUBCOMMANDS`.

Each module ``cdpr_dq.cli.<name>`` defines ``register(subparsers)``, which adds its parser and
sets ``func=<callable(args) -> int>`` with ``set_defaults``.  Subcommand modules import their
heavy dependencies inside ``func`` so that ``cdpr-dq --help`` stays fast.
"""

import argparse
import importlib
import os
import signal
import sys
from typing import Optional, Sequence

from cdpr_dq import __version__
from cdpr_dq.cli.errors import CliError
from cdpr_dq.cli.termination import Terminated, forget, terminate

SUBCOMMANDS = (
    'bench',
    'simulate',
    'replay',
    'report',
    'demo',
    'play',
    'calibrate',
)

PROG = 'cdpr-dq'
DEBUG_VARIABLE = 'CDPR_DQ_DEBUG'


def build_parser() -> argparse.ArgumentParser:
    """Return the ``cdpr-dq`` parser with every registered subcommand added."""
    parser = argparse.ArgumentParser(
        prog=PROG,
        description='Dual-quaternion tools for cable-driven parallel robots.')
    parser.add_argument('--version', action='version', version=f'%(prog)s {__version__}')
    subparsers = parser.add_subparsers(dest='command', metavar='COMMAND', required=True)
    for name in SUBCOMMANDS:
        importlib.import_module(f'{__name__}.{name}').register(subparsers)
    return parser


def _fail(reason: object, code: int) -> int:
    print(f'{PROG}: error: {reason}', file=sys.stderr)
    return code


def main(argv: Optional[Sequence[str]] = None) -> int:
    """
    Run ``cdpr-dq`` with ``argv`` (default: the process arguments) and return the exit code.

    Exit codes: 0 success, 1 an unexpected OS or value error (one line; set ``CDPR_DQ_DEBUG=1``
    for the traceback), 2 a usage error or :class:`CliError`, 130 interrupted by Ctrl-C
    (SIGINT), 143 terminated by SIGTERM.  Either signal removes what was being written.
    """
    previous = signal.signal(signal.SIGTERM, terminate)
    try:
        args = build_parser().parse_args(argv)
        return int(args.func(args) or 0)
    except CliError as error:
        return _fail(error, 2)
    except Terminated:
        return _fail('terminated', 143)
    except KeyboardInterrupt:
        return _fail('interrupted', 130)
    except BrokenPipeError:
        # The reader (e.g. ``| head``) went away; point stdout at devnull so the interpreter's
        # final flush does not raise again.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except (OSError, ValueError) as error:
        if os.environ.get(DEBUG_VARIABLE):
            raise
        return _fail(error, 1)
    finally:
        signal.signal(signal.SIGTERM, previous)
        forget()
