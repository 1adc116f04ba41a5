"""
The flag vocabulary the ``hacoll`` subcommands share.

``--scene`` is the scene file in every subcommand; other YAML inputs have their own flag
(``--planner-config``, ``--eval-config``). ``--config`` keeps working where it meant one of
them, with a deprecation warning on stderr naming the new flag.
"""

from __future__ import annotations

import argparse
import sys
from typing import Any


def add_scene_argument(parser: argparse.ArgumentParser, help_text: str | None = None) -> None:
    """Declare ``--scene YAML`` (dest ``scene``; default ``None`` = ``config/scene.yaml``)."""
    parser.add_argument('--scene', metavar='SCENE_YAML', default=None,
                        help=help_text or 'scene file (grid, cameras, obstacles, robot, tasks); '
                                          'default config/scene.yaml')


class _DeprecatedAlias(argparse.Action):
    """An old flag that stores into the new flag's ``dest`` and warns once on stderr."""

    def __init__(self, option_strings, dest, new_flag: str = '', **kwargs: Any) -> None:
        self.new_flag = new_flag
        super().__init__(option_strings, dest, **kwargs)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        current = getattr(namespace, self.dest, None)
        if current is not None and current != values:
            parser.error(f'{option_string} is the old name of {self.new_flag}: give one of them')
        print(f'{parser.prog}: warning: {option_string} is deprecated here, use '
              f'{self.new_flag} {values}', file=sys.stderr)
        setattr(namespace, self.dest, values)


def add_deprecated_config(parser: argparse.ArgumentParser, new_flag: str, dest: str) -> None:
    """Declare the old ``--config`` as a deprecated alias of ``new_flag`` (same ``dest``)."""
    parser.add_argument('--config', dest=dest, metavar='YAML', action=_DeprecatedAlias,
                        new_flag=new_flag, default=argparse.SUPPRESS,
                        help=f'deprecated: old name of {new_flag}')
