"""Every command's --help ends with an example line; --version prints the version."""
import pytest

from featrecon import __version__
from featrecon.cli import build_parser, main


def _commands():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.dest == "command")
    return sorted(sub.choices)


@pytest.mark.parametrize("name", _commands())
def test_every_command_help_has_an_example(name, capsys):
    with pytest.raises(SystemExit) as exc:
        main([name, "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    example = out.split("example:", 1)[1].strip().splitlines()
    assert example and example[0].startswith(f"featrecon {name}")


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0 and capsys.readouterr().out.strip() == f"featrecon {__version__}"
