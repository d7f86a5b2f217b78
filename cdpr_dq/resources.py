"""
Locate the package's data files (``config/*.yaml``) from a checkout or an installed package.

numpy- and rclpy-free, so the command line and the nodes can both use it.  Two layouts exist:

* a source checkout (also what ``pip install -e`` and ``colcon build --symlink-install`` run
  from): ``<checkout>/config`` beside ``<checkout>/package.xml``;
* an installed ROS 2 package (``colcon build``, ``pip install``): ``share/cdpr_dq/config`` under
  a prefix that ament_index finds on ``AMENT_PREFIX_PATH``, or else under the running
  interpreter's prefix (a plain ``pip install`` into a virtual environment, where nothing
  sets ``AMENT_PREFIX_PATH``).

The checkout is looked at first because it is never stale: an editable install copies data files
once, at install time, while the checkout holds the files being edited.
"""

import os
import sys
from pathlib import Path, PurePosixPath
from typing import List

PACKAGE = 'cdpr_dq'
CONFIG = 'config'


def source_config_dir() -> Path:
    """
    Return ``config/`` of the checkout this module was imported from.

    Raises
    ------
    FileNotFoundError
        When this module does not run from a checkout (no ``package.xml`` beside the package).

    """
    root = Path(__file__).resolve().parent.parent
    if not (root / 'package.xml').is_file():
        raise FileNotFoundError(f'{root} is not a {PACKAGE} checkout (no package.xml)')
    return root / CONFIG


def share_config_dir() -> Path:
    """
    Return ``share/cdpr_dq/config`` of the installed package that ament_index finds.

    Raises
    ------
    FileNotFoundError
        When ament_index_python is missing, ``AMENT_PREFIX_PATH`` is unset, or it names no
        prefix holding ``cdpr_dq``.

    """
    try:
        from ament_index_python.packages import get_package_share_directory
    except ImportError as error:
        raise FileNotFoundError(f'ament_index_python is not installed ({error})') from None
    try:
        return Path(get_package_share_directory(PACKAGE)) / CONFIG
    except (LookupError, OSError, ValueError) as error:
        raise FileNotFoundError(f'ament index: {error}') from None


def prefix_config_dir() -> Path:
    """
    Return ``share/cdpr_dq/config`` under the interpreter's prefix (``sys.prefix``).

    Where ``pip install`` puts the data files of a virtual environment or a user's Python.

    Raises
    ------
    FileNotFoundError
        When that prefix holds no such directory.

    """
    directory = Path(sys.prefix) / 'share' / PACKAGE / CONFIG
    if not directory.is_dir():
        raise FileNotFoundError(f'{directory}: no such directory')
    return directory


def config_dirs() -> List[Path]:
    """Return the existing config directories, most authoritative first (checkout, share)."""
    found = []
    for locate in (source_config_dir, share_config_dir, prefix_config_dir):
        try:
            directory = locate()
        except FileNotFoundError:
            continue
        if directory.is_dir() and directory not in found:
            found.append(directory)
    return found


def config_path(name: str) -> Path:
    """
    Return the path of the shipped config file ``name``, e.g. ``'cogiro.yaml'``.

    Parameters
    ----------
    name : str
        Path relative to ``config/`` with ``/`` separators (``'waypoints/square.yaml'``).

    Raises
    ------
    ValueError
        When ``name`` is empty, absolute or leaves ``config/`` (``..``).
    FileNotFoundError
        When no config directory holds ``name``; the message lists the directories searched.

    """
    relative = PurePosixPath(name)
    if not name or relative.is_absolute() or '..' in relative.parts or os.path.isabs(name):
        raise ValueError(f'config name {name!r} must be a relative path inside config/')
    directories = config_dirs()
    for directory in directories:
        candidate = directory.joinpath(*relative.parts)
        if candidate.is_file():
            return candidate
    searched = ', '.join(str(directory) for directory in directories) or 'no config directory'
    raise FileNotFoundError(f'config file {name!r} not found (searched: {searched})')
