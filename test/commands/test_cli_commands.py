"""The ``hacoll`` subcommands are the modules ``cli.COMMANDS`` names, not the helpers beside."""

from pathlib import Path

from hacoll_ros import cli

COMMANDS_DIR = Path(cli.__file__).resolve().parent / 'commands'
#: Modules in hacoll_ros/commands that are not subcommands.
HELPERS = {'__init__', 'flags', 'demo_client'}


def test_every_module_of_commands_is_a_subcommand_or_a_known_helper():
    modules = {p.stem for p in COMMANDS_DIR.glob('*.py')}
    assert set(cli.COMMANDS.values()) <= modules
    assert modules - set(cli.COMMANDS.values()) == HELPERS


def test_the_demo_client_is_no_subcommand():
    parser = cli.build_parser()
    choices = parser._subparsers._group_actions[0].choices
    assert set(choices) == set(cli.COMMANDS)
    assert not any('client' in name for name in choices)


def test_help_lists_the_subcommands_only(capsys):
    try:
        cli.main(['--help'])
    except SystemExit as exc:
        assert exc.code == 0
    out = capsys.readouterr().out
    assert 'demo' in out and 'demo_client' not in out and 'demo-client' not in out
