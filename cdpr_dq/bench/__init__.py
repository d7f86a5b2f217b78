"""Benchmarks run by ``cdpr-dq bench``: medians and ratios against in-process baselines."""
