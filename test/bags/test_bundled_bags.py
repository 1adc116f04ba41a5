"""bags/: the bundled demonstrations, read back with an independent reader (mcap_ros2)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages

from hacoll_ros.core.maps.scene import Scene
from hacoll_ros.sim.human_demos import (DEFAULT_SEED, Camera, simulate_trial, task_regions,
                                        trial_bags, write_trial_bag)

BAGS = Path(__file__).resolve().parents[2] / 'bags'
RAW = Scene.load().raw
CAMERA = Camera.from_config(RAW['camera'])
REGIONS = task_regions(RAW)
TASKS = ('short', 'long')
PERIOD_NS = round(1e9 / 30)


def decode(bag: Path) -> list:
    files = sorted(bag.glob('*.mcap'))
    assert len(files) == 1, bag
    return list(read_ros2_messages(str(files[0])))


#: Trials decoded message by message (all 40 take ~20 s on 2 cores; first, middle, last of
#: each task); every bag's counts and schema are checked from its summary in the other tests.
DECODED_TRIALS = (0, 10, 19)


@pytest.fixture(scope='module')
def decoded():
    return {task: [decode(p) for p in trial_bags(task, root=BAGS, trials=DECODED_TRIALS)]
            for task in TASKS}


def test_layout_index_and_size():
    index = yaml.safe_load((BAGS / 'index.yaml').read_text())
    assert index['seed'] == DEFAULT_SEED and index['topic'] == '/body_tracking_data'
    for task in TASKS:
        entries = index['tasks'][task]
        assert [e['trial'] for e in entries] == list(range(20))
        paths = trial_bags(task, root=BAGS)
        assert [p.relative_to(BAGS).as_posix() for p in paths] == [e['path'] for e in entries]
        for p, e in zip(paths, entries):
            meta = yaml.safe_load((p / 'metadata.yaml').read_text())[
                'rosbag2_bagfile_information']
            assert meta['storage_identifier'] == 'mcap' and meta['version'] == 9
            assert meta['message_count'] == e['messages']
            assert meta['custom_data']['hacoll.task'] == task
            assert meta['custom_data']['hacoll.trial'] == str(e['trial'])
    assert [p.name for p in trial_bags('long', root=BAGS, trials=[3, 17])] == \
        ['trial_03', 'trial_17']
    total = sum(f.stat().st_size for f in BAGS.rglob('*') if f.is_file())
    assert total < 20e6


def test_rosbag2_mcap_profile_and_zstd_chunks():
    for task in TASKS:
        for p in trial_bags(task, root=BAGS):
            with open(next(p.glob('*.mcap')), 'rb') as fh:
                reader = make_reader(fh)
                summary = reader.get_summary()
                assert reader.get_header().profile == 'ros2'
                assert [m.name for m in reader.iter_metadata()] == ['rosbag2']
            meta = yaml.safe_load((p / 'metadata.yaml').read_text())[
                'rosbag2_bagfile_information']
            assert summary.statistics.message_count == meta['message_count'] > 200
            (ch,) = summary.channels.values()
            assert ch.topic == '/body_tracking_data' and ch.message_encoding == 'cdr'
            assert 'offered_qos_profiles' in ch.metadata
            schema = summary.schemas[ch.schema_id]
            assert (schema.name, schema.encoding) == ('visualization_msgs/msg/MarkerArray',
                                                      'ros2msg')
            assert {c.compression for c in summary.chunk_indexes} == {'zstd'}


def test_azure_kinect_marker_layout(decoded):
    frame = RAW['camera']['frame']
    for task in TASKS:
        for msgs in decoded[task]:
            stamps = []
            for m in msgs:
                ma = m.ros_msg
                assert m.channel.topic == '/body_tracking_data'
                ids = [mk.id for mk in ma.markers]
                bodies = sorted({i // 100 for i in ids})
                assert ids == [b * 100 + j for b in bodies for j in range(32)]
                assert set(bodies) <= {1, 2}
                for mk in ma.markers:
                    assert mk.type == 2 and mk.action == 0
                    assert mk.header.frame_id == frame
                    assert (mk.lifetime.sec, mk.lifetime.nanosec) == (0, 250_000_000)
                if ma.markers:
                    st = ma.markers[0].header.stamp
                    stamps.append(st.sec * 10**9 + st.nanosec)
                    assert m.log_time_ns > stamps[-1]            # received after capture
            steps = np.diff(stamps)
            assert np.all(steps % PERIOD_NS == 0) and np.all(steps > 0)   # 30 Hz, drops
            assert np.mean(steps == PERIOD_NS) > 0.9
            assert not msgs[0].ros_msg.markers                   # body not yet tracked


def test_worker_hands_in_the_task_region(decoded):
    for task in TASKS:
        c = np.asarray(REGIONS[task].work_center)
        r = REGIONS[task].work_radius
        near, frames, seconds = 0, 0, []
        for msgs in decoded[task]:
            t0 = msgs[0].log_time_ns
            seconds.append((msgs[-1].log_time_ns - t0) / 1e9)
            for m in msgs:
                mk = {x.id: x.pose.position for x in m.ros_msg.markers}
                if 108 not in mk:
                    continue
                hands = np.array([[mk[i].x, mk[i].y, mk[i].z] for i in (108, 115)])
                d = np.linalg.norm(CAMERA.to_world(hands) - c, axis=1)
                near += d.min() < 1.5 * r
                frames += 1
        assert near / frames > 0.4, task
        lo, hi = REGIONS[task].trial_duration
        assert lo - 0.5 < min(seconds) and max(seconds) < hi
    # the long task has longer trials than the short one
    assert np.mean([len(m) for m in decoded['long']]) > 1.3 * np.mean(
        [len(m) for m in decoded['short']])


def test_some_trials_have_a_second_person(decoded):
    with_two = [any(any(x.id >= 200 for x in m.ros_msg.markers) for m in msgs)
                for task in TASKS for msgs in decoded[task]]
    assert 0 < sum(with_two) < len(with_two)


@pytest.mark.parametrize('task,index', [('short', 7), ('long', 12)])
def test_generator_reproduces_the_bundled_bag(tmp_path, task, index):
    trial = simulate_trial(task, index, seed=DEFAULT_SEED)
    out = write_trial_bag(tmp_path / f'trial_{index:02d}', trial, RAW['camera']['frame'])
    bundled = BAGS / task / f'trial_{index:02d}'
    assert (out / f'trial_{index:02d}_0.mcap').read_bytes() == \
        (bundled / f'trial_{index:02d}_0.mcap').read_bytes()
    assert (out / 'metadata.yaml').read_text() == (bundled / 'metadata.yaml').read_text()
