"""
The module paths of cdpr_dq 0.1 before its subpackages, kept for one release.

``import cdpr_dq.dualquat as dq`` and the other old paths still give the module, now at its
new place (:data:`MOVED`), with a DeprecationWarning naming it; the names in it are the same.
"""

from __future__ import annotations

import importlib
import importlib.abc
import importlib.machinery
import importlib.util
import sys
import warnings
from types import ModuleType
from typing import Optional, Sequence

MOVED = {
    'cdpr_dq.dualquat': 'cdpr_dq.algebra.dualquat', 'cdpr_dq.lie': 'cdpr_dq.algebra.lie',
    'cdpr_dq.robot': 'cdpr_dq.model.robot', 'cdpr_dq.inputs': 'cdpr_dq.model.inputs',
    'cdpr_dq.markers': 'cdpr_dq.model.markers', 'cdpr_dq.fk': 'cdpr_dq.estimation.fk',
    'cdpr_dq.estimator': 'cdpr_dq.estimation.estimator',
    'cdpr_dq.chi2': 'cdpr_dq.estimation.chi2',
    'cdpr_dq.calibration': 'cdpr_dq.estimation.calibration',
    'cdpr_dq.waypoints': 'cdpr_dq.motion.waypoints',
    'cdpr_dq.trajectory': 'cdpr_dq.motion.trajectory',
    'cdpr_dq.dynamics': 'cdpr_dq.motion.dynamics', 'cdpr_dq.tensions': 'cdpr_dq.motion.tensions',
    'cdpr_dq.simulation': 'cdpr_dq.motion.simulation', 'cdpr_dq.bag': 'cdpr_dq.bags.reader',
    'cdpr_dq.cdr': 'cdpr_dq.bags.cdr', 'cdpr_dq.mcap_writer': 'cdpr_dq.bags.mcap_writer',
    'cdpr_dq.bag_replay': 'cdpr_dq.bags.replay',
    'cdpr_dq.estimate_topics': 'cdpr_dq.bags.topics',
}
"""Old module path → new one."""


class MovedModules(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Import finder that answers an old path of :data:`MOVED` with the module's new one."""

    def find_spec(self, fullname: str, path: Optional[Sequence[str]],
                  target: Optional[ModuleType] = None) -> Optional[importlib.machinery.ModuleSpec]:
        """Return a spec loading the new module for an old path, else None."""
        if fullname not in MOVED:
            return None
        return importlib.util.spec_from_loader(fullname, self)

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType:
        """Warn, then return the module at its new path (imported if need be)."""
        warnings.warn(f'{spec.name} is now {MOVED[spec.name]}; the old path goes in the next '
                      'release', DeprecationWarning, stacklevel=2)
        return importlib.import_module(MOVED[spec.name])

    def exec_module(self, module: ModuleType) -> None:
        """Do nothing: the new module ran when it was imported."""


def install() -> None:
    """Put :class:`MovedModules` on ``sys.meta_path`` once."""
    if not any(isinstance(finder, MovedModules) for finder in sys.meta_path):
        sys.meta_path.append(MovedModules())
