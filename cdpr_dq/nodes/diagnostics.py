"""
The ``fk_node`` diagnostics: per-second statistics of the estimator as a DiagnosticStatus.

:class:`SolveStatistics` collects one record per input message between two reports;
:func:`status_message` turns a window and the estimator's running counts into a
diagnostic_msgs/DiagnosticStatus with level OK, WARN or ERROR and the reason in its message.
"""

from __future__ import annotations

import math
import statistics
from collections import Counter
from typing import List, Sequence

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

from cdpr_dq.estimation.estimator import Drop, DropReason, Estimate, Event

STATUS_NAME = "cdpr_fk: forward kinematics"
"""DiagnosticStatus.name of the node's status."""

KEYS = (
    "input_rate_hz", "messages", "published", "solve_time_median_us", "solve_time_max_us",
    "iterations_median", "iterations_max", "residual_rms_median_m", "residual_rms_max_m",
    "condition_max", "cold_starts", "degraded_solves",
    *(f"dropped_{reason.value}" for reason in DropReason),
    *(event.value for event in Event if event not in (Event.COLD_START, Event.DEGRADED)),
    "dropped_total", "excluded_cables", "suspected_cables", "persistent_fault", "tensions_n",
    "tensions_estimated",
)
"""Every key of the status values, in order (counters are totals since start-up)."""


class SolveStatistics:
    """Records of the messages seen since the last report."""

    def __init__(self) -> None:
        """Start an empty window."""
        self.messages = 0
        self.solve_times: List[float] = []
        self.iterations: List[int] = []
        self.residuals: List[float] = []
        self.conditions: List[float] = []
        self.drops: Counter = Counter()
        self.degraded = 0
        self.left_out = ""
        self.excluded: Counter = Counter()
        self.suspected = ""
        self.held: tuple = ()
        self.tensions = None
        self.tensions_estimated = False

    def add(self, result, left_out: str = "") -> None:
        """Record one estimator result (an Estimate or a Drop); ``left_out`` as it says."""
        self.messages += 1
        if isinstance(result, Estimate):
            self.solve_times.append(result.solve_time_s)
            self.iterations.append(result.iterations)
            self.residuals.append(result.residual_rms)
            self.conditions.append(result.condition)
            if result.tensions is not None:
                self.tensions = result.tensions
                self.tensions_estimated = result.tensions_estimated
            if result.degraded:
                self.degraded += 1
                self.left_out = left_out or self.left_out
        elif isinstance(result, Drop):
            self.drops[result.reason] += 1
            if result.solve_time_s > 0.0:
                self.solve_times.append(result.solve_time_s)

    @property
    def published(self) -> int:
        """Return the number of messages that produced an estimate."""
        return len(self.iterations)


def _median(values: list) -> float:
    return float(statistics.median(values)) if values else 0.0


def _maximum(values: list) -> float:
    return float(max(values)) if values else 0.0


def level_and_message(window: SolveStatistics, period_s: float) -> tuple:
    """
    Return (level, message) of one window.

    ERROR when messages arrived but none gave a pose (with the commonest drop reason), or
    a cable has been excluded by fault isolation for ``fault_hold_s``; WARN when no message
    arrived, or some were dropped or solved with fewer cables, or the cable lengths failed
    the fault test without a cable to blame; OK otherwise.
    """
    if window.held:
        return DiagnosticStatus.ERROR, f"persistent fault on {', '.join(window.held)}: excluded"
    if window.messages == 0:
        return DiagnosticStatus.WARN, f"no input on cable_states for {period_s:.1f} s"
    if window.published == 0:
        reason, _ = window.drops.most_common(1)[0]
        return DiagnosticStatus.ERROR, f"no pose estimated: every message dropped ({reason.value})"
    if window.drops:
        summary = ", ".join(f"{count} {reason.value}"
                            for reason, count in window.drops.most_common())
        return DiagnosticStatus.WARN, f"dropped {summary}"
    if window.degraded:
        reason = window.left_out or "fewer cables than the robot has"
        return DiagnosticStatus.WARN, f"{window.degraded} degraded solves ({reason})"
    if window.suspected:
        return DiagnosticStatus.WARN, (f"cable lengths disagree: {window.suspected} is faulty "
                                       "(the geometry cannot tell which)")
    return DiagnosticStatus.OK, "estimating"


def left_out_cables(cable_names: Sequence[str], names: Sequence[str],
                    positions: Sequence[float], cables_used: Sequence[bool],
                    excluded: Sequence[int] = ()) -> str:
    """
    Return which robot cables a solve left out, and why, as one line.

    E.g. ``left out c3 (length nan), c8 (not in the message)``; ``cables_used`` (n,) and
    ``excluded`` (cable indices) are the Estimate's, ``names`` and ``positions`` the message's.
    """
    lengths = dict(zip(names, positions))
    parts = []
    for index, name in enumerate(cable_names):
        if cables_used[index] and index not in excluded:
            continue
        length = lengths.get(name)
        if index in excluded:
            why = "excluded by fault isolation"
        elif length is None:
            why = "not in the message"
        elif not math.isfinite(length):
            why = f"length {length}"
        else:
            why = f"length {length:g} m, not positive"
        parts.append(f"{name} ({why})")
    return "left out " + ", ".join(parts)


def status_message(window: SolveStatistics, counts: Counter, period_s: float,
                   hardware_id: str = "") -> DiagnosticStatus:
    """
    Build the DiagnosticStatus of one window.

    Parameters
    ----------
    window : SolveStatistics
        The messages since the previous report.
    counts : collections.Counter
        The estimator's totals by DropReason and Event since start-up.
    period_s : float
        Length of the window, s.
    hardware_id : str
        DiagnosticStatus.hardware_id.

    """
    level, message = level_and_message(window, period_s)
    values = {
        "input_rate_hz": window.messages / period_s if period_s > 0 else 0.0,
        "messages": window.messages,
        "published": window.published,
        "solve_time_median_us": _median(window.solve_times) * 1e6,
        "solve_time_max_us": _maximum(window.solve_times) * 1e6,
        "iterations_median": _median(window.iterations),
        "iterations_max": _maximum(window.iterations),
        "residual_rms_median_m": _median(window.residuals),
        "residual_rms_max_m": _maximum(window.residuals),
        "condition_max": _maximum(window.conditions),
        "cold_starts": counts[Event.COLD_START],
        "degraded_solves": counts[Event.DEGRADED],
        "dropped_total": sum(counts[reason] for reason in DropReason),
        "excluded_cables": ", ".join(f"{name}: {count}"
                                     for name, count in window.excluded.most_common()),
        "suspected_cables": window.suspected,
        "persistent_fault": ", ".join(window.held),
        "tensions_n": "" if window.tensions is None else
        ", ".join(f"{value:.6g}" for value in window.tensions),
        "tensions_estimated": window.tensions_estimated,
    }
    for reason in DropReason:
        values[f"dropped_{reason.value}"] = counts[reason]
    for event in Event:
        values.setdefault(event.value, counts[event])
    return DiagnosticStatus(
        level=level, name=STATUS_NAME, message=message,
        hardware_id=hardware_id,
        values=[KeyValue(key=key, value=_format(values[key])) for key in KEYS])


def _format(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)
