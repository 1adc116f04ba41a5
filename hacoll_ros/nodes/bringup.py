"""
Start the hacoll_ros node suite from one config file and shut it down cleanly.

There is no ``ros2 launch`` in a wheel-only ROS install, so ``bringup`` is a small process
supervisor: it starts each configured node as its own process (``python -m
hacoll_ros.nodes.<name> --ros-args --params-file ...``), forwards SIGINT/SIGTERM to all of them,
waits for them to exit (killing stragglers after a grace period) and returns non-zero when a node
failed. On a full ROS install, ``launch/hacoll.launch.py`` does the same through ``ros2 launch``.

Usage::

    bringup [--config config/bringup.yaml] [--nodes a,b] [--params-file extra.yaml]
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import yaml

from hacoll_ros.core.errors import ConfigError
from hacoll_ros.core.scene import default_config_dir

LOG = logging.getLogger('bringup')

#: Every node executable of the package.
KNOWN_NODES = ('skeleton_ingest', 'occupancy_mapper', 'costmap_publisher', 'stomp_planner',
               'session_recorder', 'bag_player')


@dataclass(frozen=True)
class BringupConfig:
    """What to start: node names, extra parameter files, the scene file, respawn policy."""

    nodes: tuple[str, ...]
    params_files: tuple[str, ...] = ()
    scene_file: str = ''
    respawn: bool = False
    grace_s: float = 10.0

    def __post_init__(self) -> None:
        unknown = [n for n in self.nodes if n not in KNOWN_NODES]
        if unknown:
            raise ConfigError(f'unknown nodes {unknown}; known: {list(KNOWN_NODES)}')
        if not self.nodes:
            raise ConfigError('bringup needs at least one node')
        if len(set(self.nodes)) != len(self.nodes):
            raise ConfigError(f'a node is listed twice: {list(self.nodes)}')
        for path in self.params_files:
            if not Path(path).is_file():
                raise ConfigError(f'params file {path} does not exist')
        if self.grace_s <= 0:
            raise ConfigError('grace_s must be > 0')

    @classmethod
    def load(cls, path: str | Path | None) -> 'BringupConfig':
        """Read a bringup YAML (``None`` = the bundled config/bringup.yaml)."""
        path = Path(path) if path else default_config_dir() / 'bringup.yaml'
        try:
            cfg = yaml.safe_load(path.read_text(encoding='utf-8')) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise ConfigError(f'cannot read bringup config {path}: {exc}') from None
        base = path.parent
        files = tuple(str((base / p) if not Path(p).is_absolute() else p)
                      for p in cfg.get('params_files') or ())
        return cls(nodes=tuple(cfg.get('nodes') or ()), params_files=files,
                   scene_file=str(cfg.get('scene_file') or ''),
                   respawn=bool(cfg.get('respawn', False)),
                   grace_s=float(cfg.get('grace_s', 10.0)))


def node_command(name: str, config: BringupConfig,
                 extra_ros_args: Sequence[str] = ()) -> list[str]:
    """Command line that starts node ``name`` with its parameters."""
    cmd = [sys.executable, '-m', f'hacoll_ros.nodes.{name}', '--ros-args']
    own = default_config_dir() / f'{name}.yaml'
    if own.is_file():
        cmd += ['--params-file', str(own)]
    for path in config.params_files:
        cmd += ['--params-file', path]
    if config.scene_file:
        cmd += ['-p', f'scene_file:={config.scene_file}']
    cmd += list(extra_ros_args)
    return cmd


class Supervisor:
    """Starts node processes, watches them, and stops them all together."""

    def __init__(self, config: BringupConfig, extra_ros_args: Sequence[str] = (),
                 env: dict | None = None, log_dir: Path | None = None) -> None:
        self.config = config
        self.log_dir = log_dir
        self.extra_ros_args = tuple(extra_ros_args)
        self.env = dict(os.environ if env is None else env)
        self.procs: dict[str, subprocess.Popen] = {}
        self.failed: dict[str, int] = {}
        self._stopping = False

    def start(self) -> None:
        """Start every configured node."""
        for name in self.config.nodes:
            self._spawn(name)

    def _spawn(self, name: str) -> None:
        cmd = node_command(name, self.config, self.extra_ros_args)
        LOG.info('starting %s', name)
        out = None
        if self.log_dir is not None:
            out = open(Path(self.log_dir) / f'{name}.log', 'ab')
        self.procs[name] = subprocess.Popen(cmd, env=self.env, stdout=out,
                                            stderr=subprocess.STDOUT if out else None)
        if out is not None:
            out.close()

    def exited(self) -> dict[str, int]:
        """Nodes that have exited so far, with their exit codes."""
        return {n: p.returncode for n, p in self.procs.items() if p.poll() is not None}

    def poll(self) -> bool:
        """Check the nodes once; returns False when every node has exited."""
        alive = False
        for name, proc in list(self.procs.items()):
            code = proc.poll()
            if code is None:
                alive = True
                continue
            if code != 0 and not self._stopping:
                LOG.error('%s exited with code %d', name, code)
                self.failed[name] = code
                if self.config.respawn:
                    self._spawn(name)
                    alive = True
                    continue
            self.procs.pop(name)
        return alive

    def stop(self, sig: int = signal.SIGINT) -> None:
        """Signal every node, wait ``grace_s``, then kill what is left."""
        self._stopping = True
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(sig)
        deadline = time.monotonic() + self.config.grace_s
        for name, proc in self.procs.items():
            try:
                proc.wait(max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                LOG.warning('%s did not stop within %.0f s: killing it', name,
                            self.config.grace_s)
                proc.kill()
                proc.wait(5)
            if proc.returncode not in (0, -signal.SIGINT, -signal.SIGTERM, 130, 143):
                self.failed.setdefault(name, proc.returncode)
        self.procs.clear()


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``bringup`` console script."""
    parser = argparse.ArgumentParser(prog='bringup', description=__doc__.splitlines()[0])
    parser.add_argument('--config', help='bringup YAML (default: the bundled one)')
    parser.add_argument('--nodes', help='comma-separated node list overriding the config')
    parser.add_argument('--params-file', action='append', default=[],
                        help='extra ROS parameter file for every node (repeatable)')
    parser.add_argument('--scene-file', help='scene YAML for every node')
    args, ros_args = parser.parse_known_args(argv)
    logging.basicConfig(level=logging.INFO, format='[bringup] %(levelname)s %(message)s')
    try:
        config = BringupConfig.load(args.config)
        if args.nodes or args.params_file or args.scene_file:
            config = BringupConfig(
                nodes=tuple(args.nodes.split(',')) if args.nodes else config.nodes,
                params_files=config.params_files + tuple(args.params_file),
                scene_file=args.scene_file or config.scene_file,
                respawn=config.respawn, grace_s=config.grace_s)
    except ConfigError as exc:
        print(f'bringup: error: {exc}', file=sys.stderr)
        return 2
    if ros_args and ros_args[0] == '--ros-args':
        ros_args = ros_args[1:]
    sup = Supervisor(config, ros_args)
    stop_signal: list[int] = []

    def _on_signal(signum, _frame):
        stop_signal.append(signum)

    signal.signal(signal.SIGINT, _on_signal)
    signal.signal(signal.SIGTERM, _on_signal)
    sup.start()
    try:
        while not stop_signal and sup.poll():
            time.sleep(0.2)
    finally:
        sup.stop(stop_signal[0] if stop_signal else signal.SIGINT)
    if sup.failed:
        LOG.error('nodes that failed: %s', sup.failed)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
