"""Start real node executables as processes and wait on real DDS traffic."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import yaml

REPO = Path(__file__).resolve().parents[2]


def write_params(tmp_path: Path, node_name: str, params: dict) -> Path:
    """Write a ``node_name: ros__parameters:`` YAML file and return its path."""
    path = tmp_path / f'{node_name}.yaml'
    path.write_text(yaml.safe_dump({node_name: {'ros__parameters': params}}))
    return path


def start_node(module: str, *ros_args: str, params_file: Path | None = None,
               extra_args: tuple[str, ...] = (), log_path: Path | None = None
               ) -> subprocess.Popen:
    """Start ``python -m hacoll_ros.nodes.<module>`` with the test's ROS environment."""
    cmd = [sys.executable, '-m', f'hacoll_ros.nodes.{module}', *extra_args]
    if params_file or ros_args:
        cmd += ['--ros-args']
        if params_file:
            cmd += ['--params-file', str(params_file)]
        cmd += list(ros_args)
    out = open(log_path, 'wb') if log_path else subprocess.DEVNULL
    return subprocess.Popen(cmd, cwd=REPO, env=dict(os.environ), stdout=out,
                            stderr=subprocess.STDOUT, start_new_session=True)


def stop_process(proc: subprocess.Popen, sig: int = signal.SIGINT, timeout: float = 10.0) -> int:
    """Send ``sig`` and wait; kill after ``timeout`` s. Returns the exit code."""
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return proc.returncode


def spin_until(node, predicate: Callable[[], bool], timeout: float = 20.0) -> bool:
    """Spin ``node`` until ``predicate()`` is true or ``timeout`` seconds pass."""
    import rclpy
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
        if predicate():
            return True
    return predicate()
