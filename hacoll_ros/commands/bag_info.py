"""
``hacoll bag-info BAG``: topics, types, message counts and duration of rosbag2 bags.

Counts and times come from the MCAP summaries (or the sqlite tables). Where a file's
Statistics record disagrees with its chunk index, or ``metadata.yaml`` with the files, start,
duration and counts are taken from the messages and a ``Note:`` line (``notes`` in ``--json``)
says what disagreed.
"""

from __future__ import annotations

import argparse
import datetime
import json

from hacoll_ros.io.bags import BagReadReport, open_bag

HELP = 'show topics, types, message counts and duration of rosbag2 bags (dir, .mcap, .db3)'


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the arguments of ``hacoll bag-info``."""
    parser.add_argument('bags', nargs='+', metavar='BAG',
                        help='rosbag2 bag directory or bare .mcap / .db3 file')
    parser.add_argument('--verify', action='store_true',
                        help='also read and deserialize every message and report what is '
                             'unreadable (truncation, corrupt chunks, undecodable types)')
    parser.add_argument('--json', action='store_true', help='machine-readable output')


def _time(ns: int) -> str:
    stamp = datetime.datetime.fromtimestamp(ns / 1e9, tz=datetime.timezone.utc)
    return f'{stamp.isoformat(timespec="milliseconds")} ({ns // 10**9}.{ns % 10**9:09d})'


def describe(path: str, verify: bool = False) -> dict:
    """Summary of one bag as a plain mapping (what ``--json`` prints)."""
    bag = open_bag(path)
    info = bag.info()
    out = {
        'path': str(info.path), 'storage': info.storage,
        'files': [str(f) for f in info.files], 'messages': info.message_count,
        'start_ns': info.start_ns, 'end_ns': info.end_ns, 'duration_s': info.duration_ns / 1e9,
        'complete': info.complete, 'custom_data': info.custom_data,
        'notes': list(info.notes),
        'topics': [{'name': t.name, 'type': t.msgtype, 'count': t.count,
                    'serialization_format': t.serialization_format,
                    'qos': [{k: q[k] for k in ('reliability', 'durability', 'history', 'depth')
                             if k in q} for q in t.offered_qos_profiles]}
                   for t in info.topic_info.values()],
    }
    if verify:
        report = BagReadReport()
        for _ in bag.messages(report=report):
            pass
        out['verify'] = {'ok': report.ok, 'read': report.messages,
                         'undecodable': report.undecodable,
                         'decode_errors': report.decode_errors,
                         'corrupt_chunks': report.corrupt_chunks,
                         'truncated_files': report.truncated_files,
                         'undecodable_topics': report.undecodable_topics,
                         'problems': report.problems}
    return out


def _print(d: dict) -> None:
    print(f'Bag:          {d["path"]}')
    print(f'Storage:      {d["storage"]} ({len(d["files"])} file(s))')
    note = '' if d['complete'] else '   (no summary: counted by scanning)'
    print(f'Messages:     {d["messages"]}{note}')
    print(f'Duration:     {d["duration_s"]:.3f} s')
    if d['messages']:
        print(f'Start:        {_time(d["start_ns"])}')
        print(f'End:          {_time(d["end_ns"])}')
    width = max([len(t['name']) for t in d['topics']] + [5])
    tw = max([len(t['type']) for t in d['topics']] + [4])
    print('Topics:')
    for t in d['topics']:
        qos = ', '.join(f'{q.get("reliability", "?")}/{q.get("durability", "?")}'
                        for q in t['qos']) or '-'
        print(f'  {t["name"]:<{width}}  {t["type"]:<{tw}}  {t["count"]:>8}  qos: {qos}')
    for note in d['notes']:
        print(f'Note:         {note}')
    if d['custom_data']:
        print('Custom data:  ' + ', '.join(f'{k}={v}' for k, v in d['custom_data'].items()))
    if 'verify' in d:
        v = d['verify']
        state = 'ok' if v['ok'] else 'PROBLEMS'
        print(f'Verify:       {state}: {v["read"]} read, {v["undecodable"]} undecodable, '
              f'{v["decode_errors"]} decode errors, {v["corrupt_chunks"]} corrupt chunks, '
              f'{v["truncated_files"]} truncated files')
        for topic, reason in v['undecodable_topics'].items():
            print(f'  skipped {topic}: {reason}')
        for p in v['problems']:
            print(f'  {p}')


def run(args: argparse.Namespace) -> int:
    """Print the summary of every bag; exit 1 if ``--verify`` found problems."""
    results = [describe(b, verify=args.verify) for b in args.bags]
    if args.json:
        print(json.dumps(results if len(results) > 1 else results[0], indent=2))
    else:
        for i, d in enumerate(results):
            if i:
                print()
            _print(d)
    if args.verify and not all(d['verify']['ok'] for d in results):
        return 1
    return 0
