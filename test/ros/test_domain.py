"""claim_domain_id: a ROS_DOMAIN_ID per process, held by a file lock (tests and hacoll demo)."""

import subprocess
import sys

import pytest

from hacoll_ros.ros.domain import claim_domain_id, DOMAIN_IDS


def test_ids_held_by_another_process_or_already_claimed_are_never_handed_out(tmp_path):
    holder = subprocess.Popen(
        [sys.executable, '-c', 'import sys; from hacoll_ros.ros.domain import claim_domain_id; '
         f'print(claim_domain_id({str(tmp_path)!r}), flush=True); sys.stdin.read()'],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        held = int(holder.stdout.readline())
        mine = [claim_domain_id(str(tmp_path)) for _ in range(len(DOMAIN_IDS) - 1)]
        assert held not in mine and len(set(mine)) == len(mine)
        assert set(mine) | {held} == set(DOMAIN_IDS)
        with pytest.raises(RuntimeError, match='held by another process'):
            claim_domain_id(str(tmp_path))
    finally:
        holder.stdin.close()
        holder.wait(10)
    # the holder exited: the kernel dropped its lock, its id is free again
    assert claim_domain_id(str(tmp_path)) == held
