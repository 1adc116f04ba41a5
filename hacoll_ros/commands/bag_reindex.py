"""
``hacoll bag-reindex BAG``: repair an unfinished bag so standard tools open it.

Like ``ros2 bag reindex``: after a recorder was killed (SIGKILL, power loss), rewrites every
MCAP file that has no valid summary/footer (keeping every readable chunk; the old bytes are
kept as ``<file>.orig`` when part of them was unreadable) and writes ``metadata.yaml`` with the
counts, times, types and QoS found in the files. Safe to run again; a bag that is complete
only gets a fresh ``metadata.yaml``. See :mod:`hacoll_ros.io.bag_reindex`.
"""

from __future__ import annotations

import argparse
import json

from hacoll_ros.io.bag_reindex import reindex_bag

HELP = ('repair bags left by a killed recorder: rebuild MCAP summaries and metadata.yaml '
        '(like ros2 bag reindex)')


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Declare the arguments of ``hacoll bag-reindex``."""
    parser.add_argument('bags', nargs='+', metavar='BAG',
                        help='rosbag2 bag directory (or a bare .mcap file: repaired, no '
                             'metadata.yaml)')
    parser.add_argument('--no-backup', action='store_true',
                        help='do not keep the old bytes of a rewritten file as <file>.orig '
                             'when part of it was unreadable')
    parser.add_argument('--force', action='store_true',
                        help='reindex even though the bag marker names a live writer process')
    parser.add_argument('--json', action='store_true', help='machine-readable output')


def run(args: argparse.Namespace) -> int:
    """Reindex every bag; print what was done. Errors (BagError) exit 1 via the CLI."""
    out = []
    for path in args.bags:
        r = reindex_bag(path, backup=not args.no_backup, force=args.force)
        if args.json:
            out.append({
                'path': str(r.path), 'messages': r.message_count, 'topics': r.topics,
                'start_ns': r.start_ns, 'end_ns': r.end_ns,
                'metadata': str(r.metadata) if r.metadata else None,
                'was_unfinished': r.was_unfinished,
                'files': [{'path': str(f.path), 'messages': f.messages,
                           'rewritten': f.rewritten, 'dropped_bytes': f.dropped_bytes,
                           'corrupt_chunks': f.corrupt_chunks,
                           'orphan_messages': f.orphan_messages,
                           'backup': str(f.backup) if f.backup else None} for f in r.files]})
        else:
            print(r.summary())
    if args.json:
        print(json.dumps(out if len(out) > 1 else out[0], indent=2))
    return 0
