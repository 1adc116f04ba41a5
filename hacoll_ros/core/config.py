"""Reading the YAML configuration files of the package (scene, planner, body model, ...)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from hacoll_ros.core.errors import ConfigError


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
