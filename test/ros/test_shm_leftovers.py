"""shm_leftovers: the Fast DDS shared-memory files of dead processes, and only those."""

import fcntl
import mmap
import os
import signal
import subprocess
import sys

from hacoll_ros.ros.domain import claim_domain_id
from hacoll_ros.ros.shm_leftovers import leftover_groups, remove_leftovers, SHM_DIR

_NODE = r'''
import sys, rclpy
from std_msgs.msg import String
rclpy.init()
node = rclpy.create_node('shm_leftovers_probe_%d' % __import__('os').getpid())
pub = node.create_publisher(String, 'shm_leftovers_probe', 10)
print('up', flush=True)
sys.stdin.read()
'''


def _touch(path, size=0):
    with open(path, 'wb') as f:
        f.write(b'\0' * size)


def test_only_groups_nobody_maps_or_locks_are_leftovers(tmp_path):
    d = str(tmp_path)
    # a port left without its _el file and its semaphore (the one that hung new participants)
    _touch(tmp_path / 'fastrtps_port7411')
    _touch(tmp_path / 'sem.fastrtps_port7411_mutex')
    # a dead participant's segment: its _el lock is free
    _touch(tmp_path / 'fastrtps_0123abcd')
    _touch(tmp_path / 'fastrtps_0123abcd_el')
    # a live one: its _el lock is held (by this process, on another open file)
    _touch(tmp_path / 'fastdds_port7413')
    _touch(tmp_path / 'fastdds_port7413_el')
    held = os.open(tmp_path / 'fastdds_port7413_el', os.O_RDONLY)
    fcntl.flock(held, fcntl.LOCK_EX | fcntl.LOCK_NB)
    # a segment some process maps (this one), without any _el file
    _touch(tmp_path / 'fastrtps_feed', mmap.PAGESIZE)
    mapped_file = open(tmp_path / 'fastrtps_feed', 'r+b')
    mapping = mmap.mmap(mapped_file.fileno(), mmap.PAGESIZE)
    # not Fast DDS's
    for other in ('notes.txt', 'sem.other_mutex', 'fastrtps_', 'sem.fastrtps_port7411'):
        _touch(tmp_path / other)
    try:
        groups = leftover_groups(d)
        assert {k: sorted(p.name for p in v) for k, v in groups.items()} == {
            'fastrtps_port7411': ['fastrtps_port7411', 'sem.fastrtps_port7411_mutex'],
            'fastrtps_0123abcd': ['fastrtps_0123abcd', 'fastrtps_0123abcd_el']}
        removed = remove_leftovers(d)
        assert removed == ['fastrtps_0123abcd', 'fastrtps_0123abcd_el', 'fastrtps_port7411',
                           'sem.fastrtps_port7411_mutex']
        assert sorted(os.listdir(d)) == sorted([
            'fastdds_port7413', 'fastdds_port7413_el', 'fastrtps_feed', 'notes.txt',
            'sem.other_mutex', 'fastrtps_', 'sem.fastrtps_port7411'])
        assert leftover_groups(d) == {}
    finally:
        mapping.close()
        mapped_file.close()
        os.close(held)
    # both owners gone: now they are leftovers too
    assert sorted(leftover_groups(d)) == ['fastdds_port7413', 'fastrtps_feed']


def test_a_missing_directory_has_no_leftovers(tmp_path):
    assert leftover_groups(str(tmp_path / 'absent')) == {}
    assert remove_leftovers(str(tmp_path / 'absent')) == []


def _shm_files(pid):
    with open(f'/proc/{pid}/maps', encoding='utf-8') as f:
        return {line.split()[-1].rsplit('/', 1)[-1] for line in f
                if f' {SHM_DIR}/' in line and ('/fastrtps_' in line or '/fastdds_' in line)}


def test_a_live_participant_is_kept_and_a_killed_one_is_found():
    """
    A real Fast DDS participant (rclpy): kept while alive, found once killed.

    It runs alone in a domain of its own, so that no other participant maps its segment
    (a peer reads a writer's segment: it stays mapped while the peer lives).
    """
    env = dict(os.environ, ROS_DOMAIN_ID=str(claim_domain_id()))
    proc = subprocess.Popen([sys.executable, '-c', _NODE], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True, env=env)
    try:
        assert proc.stdout.readline().strip() == 'up', 'the probe node did not come up'
        mine = _shm_files(proc.pid)
        segments = {n for n in mine if not n.startswith(('fastrtps_port', 'fastdds_port'))}
        assert segments, f'the participant maps no Fast DDS segment: {sorted(mine)}'
        assert not set(leftover_groups()) & mine      # alive: none of its files is a leftover
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    # killed: its own segment is (another participant may take over the shared port files)
    groups = leftover_groups()
    assert segments <= set(groups), (sorted(segments), sorted(groups))
    for name in segments:
        assert sorted(p.name for p in groups[name]) == [name, name + '_el']
        for p in groups[name]:
            p.unlink()
