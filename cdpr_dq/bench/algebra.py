"""
Dual-quaternion algebra speed: product, normalize, exp and log on one pose and on a batch.

Each operation is timed on a single pose (a loop of ``--calls`` calls, per-call time) and on
``--batch`` poses at once (one call, per-pose time), ``--repeat`` times; the medians are
reported as calls/s. The baseline, measured in the same process, is the product of 4×4
homogeneous matrices with ``numpy.matmul`` (one pair, and ``--batch`` pairs), the usual way to
compose poses; ``vs_matmul`` is the ratio of calls/s (> 1: faster than the matrix product).
Issue targets: at least 5 million batched products/s, at most 10 µs per single-pose product.
"""

from __future__ import annotations

import argparse
from typing import Callable

import numpy as np

from cdpr_dq.algebra import dualquat as dq
from cdpr_dq.bench.timing import median_seconds

BATCH_PRODUCTS_PER_S_TARGET = 5e6
SINGLE_PRODUCT_US_TARGET = 10.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the benchmark options (all with defaults)."""
    parser.add_argument('--batch', type=int, default=1_000_000,
                        help='poses per batched call (default: %(default)s)')
    parser.add_argument('--calls', type=int, default=20_000,
                        help='single-pose calls per timing (default: %(default)s)')
    parser.add_argument('--repeat', type=int, default=5,
                        help='timings to take the median of (default: %(default)s)')
    parser.add_argument('--seed', type=int, default=0,
                        help='random seed of the poses (default: %(default)s)')


def _random_poses(rng: np.random.Generator, count: int) -> np.ndarray:
    q = rng.normal(size=(count, 4))
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    return dq.from_quaternion_translation(q, rng.uniform(-5.0, 5.0, size=(count, 3)))


def _loop(func: Callable, args: tuple, calls: int) -> Callable[[], None]:
    def run() -> None:
        for _ in range(calls):
            func(*args)
    return run


def _check(args: argparse.Namespace) -> None:
    from cdpr_dq.cli.errors import CliError
    for name in ('batch', 'calls', 'repeat'):
        if getattr(args, name) < 1:
            raise CliError(f'--{name} must be at least 1, got {getattr(args, name)}')


def run(args: argparse.Namespace) -> dict:
    """Time the algebra and the 4×4 matrix baseline; return medians, ratios and targets."""
    _check(args)
    rng = np.random.default_rng(args.seed)
    a, b = _random_poses(rng, args.batch), _random_poses(rng, args.batch)
    unnormalized = a * rng.uniform(0.5, 2.0, size=(args.batch, 1))
    theta = dq.log(a)
    ma, mb = dq.to_matrix(a), dq.to_matrix(b)
    operations = {
        'product': (dq.multiply, (a, b)),
        'normalize': (dq.normalize, (unnormalized,)),
        'exp': (dq.exp, (theta,)),
        'log': (dq.log, (a,)),
        'matmul_4x4 (baseline)': (np.matmul, (ma, mb)),
    }
    single, batched = {}, {}
    for name, (func, arrays) in operations.items():
        first = tuple(x[0] for x in arrays)
        func(*first)
        seconds = median_seconds(_loop(func, first, args.calls), args.repeat) / args.calls
        single[name] = {'calls_per_s': 1.0 / seconds, 'us_per_call': 1e6 * seconds}
        seconds = median_seconds(lambda: func(*arrays), args.repeat)
        batched[name] = {'poses_per_s': args.batch / seconds,
                         'ns_per_pose': 1e9 * seconds / args.batch}
    base_single = single['matmul_4x4 (baseline)']['calls_per_s']
    base_batched = batched['matmul_4x4 (baseline)']['poses_per_s']
    for name in operations:
        single[name]['vs_matmul'] = single[name]['calls_per_s'] / base_single
        batched[name]['vs_matmul'] = batched[name]['poses_per_s'] / base_batched
    product_rate = batched['product']['poses_per_s']
    product_us = single['product']['us_per_call']
    return {
        'batch': args.batch,
        'calls': args.calls,
        'repeat': args.repeat,
        'single_pose': single,
        'batched': batched,
        'targets': {
            'batched products/s': {'measured': product_rate,
                                   'target': BATCH_PRODUCTS_PER_S_TARGET,
                                   'met': bool(product_rate >= BATCH_PRODUCTS_PER_S_TARGET)},
            'single product us': {'measured': product_us, 'target': SINGLE_PRODUCT_US_TARGET,
                                  'met': bool(product_us <= SINGLE_PRODUCT_US_TARGET)},
        },
    }
