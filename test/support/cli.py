"""`hacoll` subcommands run through ``hacoll_ros.cli.main`` in the test process."""

import subprocess


def hacoll_here(capsys, *args) -> subprocess.CompletedProcess:
    """
    ``hacoll ARGS`` in this process: the exit code, stdout and stderr the process would give.

    For error cases: the console script runs the same ``cli.main``, and a process start is
    ~2 s of CPU on 2 cores. ``capsys`` is the test's pytest fixture.
    """
    from hacoll_ros import cli
    try:
        code = cli.main([str(a) for a in args])
    except SystemExit as exc:        # argparse's usage errors
        code = exc.code
    out = capsys.readouterr()
    return subprocess.CompletedProcess(list(args), code, out.out, out.err)
