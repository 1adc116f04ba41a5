"""
The ``hacoll`` command: offline tools (no DDS) and the end-to-end demo.

Each subcommand lives in ``hacoll_ros/commands/<name>.py`` and defines ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from hacoll_ros.core.allocator import keep_freed_memory
from hacoll_ros.core.blas import single_threaded_blas
from hacoll_ros.core.errors import HacollError

#: Subcommand name -> module under hacoll_ros.commands.
COMMANDS = {
    'build-map': 'build_map',
    'costmap': 'costmap',
    'plot-map': 'plot_map',
    'plan': 'plan',
    'bag-info': 'bag_info',
    'bag-reindex': 'bag_reindex',
    'evaluate': 'evaluate',
    'demo': 'demo',
}


def build_parser() -> argparse.ArgumentParser:
    """Parser with one subparser per available subcommand."""
    parser = argparse.ArgumentParser(prog='hacoll', description=__doc__.splitlines()[0])
    parser.add_argument('-v', '--verbose', action='store_true', help='debug logging')
    sub = parser.add_subparsers(dest='command', metavar='COMMAND')
    for name, module_name in COMMANDS.items():
        try:
            module = importlib.import_module(f'hacoll_ros.commands.{module_name}')
        except ModuleNotFoundError as exc:
            if exc.name != f'hacoll_ros.commands.{module_name}':
                raise
            continue
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``hacoll`` console script."""
    keep_freed_memory()         # numpy's temporaries reuse the heap (core.allocator)
    single_threaded_blas()      # one BLAS thread (core.blas)
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format='%(levelname)s %(name)s: %(message)s')
    if not getattr(args, '_run', None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except HacollError as exc:
        print(f'hacoll {args.command}: error: {exc}', file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == '__main__':
    sys.exit(main())
