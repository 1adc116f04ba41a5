"""Reading the YAML configuration files of the package (scene, planner, body model, ...)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from hacoll_ros.core.errors import ConfigError

#: The source tree's root (the directory holding ``config/`` and ``hacoll_ros/``).
PACKAGE_ROOT = Path(__file__).resolve().parents[2]


def default_config_dir() -> Path:
    """``config/`` of the source tree, or ``share/hacoll_ros/config`` of an install."""
    src = PACKAGE_ROOT / 'config'
    if (src / 'scene.yaml').exists():
        return src
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory('hacoll_ros')) / 'config'
    except Exception:  # noqa: BLE001 - no ament index: fall back to the source layout
        return src


def load_yaml_mapping(path: str | Path, what: str) -> dict[str, Any]:
    """
    Read a YAML file whose top level is a mapping.

    Parameters
    ----------
    path
        The file.
    what
        What the file is, for error messages (``'scene'``, ``'planner config'``, ...).

    Returns
    -------
    dict
        The parsed mapping; an empty file gives ``{}``.

    Raises
    ------
    ConfigError
        The file cannot be read, is not valid YAML, or its top level is not a mapping.

    """
    try:
        with open(path, encoding='utf-8') as fh:
            data = yaml.safe_load(fh)
    except OSError as exc:
        raise ConfigError(f'cannot read {what} {path}: {exc}') from None
    except yaml.YAMLError as exc:
        raise ConfigError(f'{what} {path} is not valid YAML: {exc}') from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f'{what} {path} must hold a mapping, not {type(data).__name__}')
    return data


def checked_number(what: str, name: str, value: Any, strict: bool = False,
                   floor: float = 0) -> float:
    """
    Return ``value`` as a finite float >= ``floor`` (> ``floor`` with ``strict``).

    ConfigError ``'<what> <name> must be a finite number >= <floor>, got <value>'`` otherwise
    (a bool is not a number): the one check behind the options dataclasses' numbers.
    """
    try:
        v = float(value)
    except (TypeError, ValueError):
        v = math.nan
    if isinstance(value, bool) or not math.isfinite(v) or v < floor or (strict and v == floor):
        raise ConfigError(f'{what} {name} must be a finite number '
                          f'{">" if strict else ">="} {floor}, got {value!r}')
    return v


def checked_flag(what: str, name: str, value: Any) -> bool:
    """Return ``value`` as a bool; ConfigError ``'<what> <name> must be true or false'``."""
    if not isinstance(value, (bool, np.bool_)):
        raise ConfigError(f'{what} {name} must be true or false, got {value!r}')
    return bool(value)
