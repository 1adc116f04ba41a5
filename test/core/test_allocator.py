"""core.allocator: the heap thresholds are set once per process, in this one too."""

import subprocess
import sys

from hacoll_ros.core import allocator


def test_the_thresholds_are_set_once_per_process():
    # test/conftest.py set them for this process; a second call changes nothing
    assert allocator.keep_freed_memory() is True
    code = ('import sys; from hacoll_ros.core import allocator as a; '
            'first = a.keep_freed_memory(1 << 20, 1 << 21); '
            'sys.exit(0 if first and a._done and a.keep_freed_memory() else 3)')
    assert subprocess.run([sys.executable, '-c', code], timeout=60).returncode == 0


def test_without_glibc_it_says_so_and_changes_nothing(monkeypatch):
    monkeypatch.setattr(allocator, '_done', False)
    monkeypatch.setattr(allocator.ctypes.util, 'find_library', lambda name: 'libnot-a-libc.so.0')
    assert allocator.keep_freed_memory() is False
    assert allocator._done is False
