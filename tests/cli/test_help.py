"""The command line a user can guess (issue 12): every option states its default, --version, one device default."""

import argparse

import pytest

from ud2e import __version__
from ud2e.cli import COMMANDS, build_parser, main


def _subparsers(parser):
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return action.choices


@pytest.mark.parametrize("command", COMMANDS)
def test_every_option_has_help_that_states_its_default(command):
    sub = _subparsers(build_parser())[command]
    text = sub.format_help()
    for action in sub._actions:
        if not action.option_strings or isinstance(action, argparse._HelpAction):
            continue
        assert action.help, f"{command} {action.option_strings[0]} has no help"
        flag = isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction))
        if not (flag or action.required):
            assert "default" in sub._get_formatter()._get_help_string(action).lower(), (command, action.dest)
    assert "(default: None)" not in text


def test_one_device_default_everywhere():
    defaults = {name: sub.get_default("device") for name, sub in _subparsers(build_parser()).items()
                if any(a.dest == "device" for a in sub._actions)}
    assert set(defaults.values()) == {"auto"} and "match" in defaults and "evaluate" in defaults


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"ud2e {__version__}"


def test_a_bad_choice_is_one_line_and_exit_2(capsys):
    assert main(["match", "a.ply", "b.ply", "-o", "out", "--up-axis", "w"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("ud2e match: error: argument --up-axis: invalid choice: 'w'")


def test_help_states_the_assumptions_and_the_pair_file_rules(capsys):
    assert main(["match", "--help"]) == 0
    text = " ".join(capsys.readouterr().out.split())
    assert "metres, Y up, facing +Z" in text
    assert "relative to the pairs file's folder" in text
