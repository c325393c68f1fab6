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


_IMPORTS_AFTER_HELP = """
import contextlib, io, json, sys
from featrecon.cli import main
for argv in json.loads(sys.argv[1]):
    with contextlib.redirect_stdout(io.StringIO()):
        try:
            main(argv)
        except SystemExit as exc:
            assert exc.code == 0, (argv, exc.code)
print(json.dumps(sorted(m for m in ("torch", "torchvision", "cv2", "matplotlib") if m in sys.modules)))
"""


def test_help_imports_no_torch():
    """``featrecon --help`` and every command's ``--help`` build the parser from the plugins' hook modules
    alone: no torch, OpenCV or matplotlib is imported (measured in a fresh interpreter)."""
    import json
    import subprocess
    import sys

    argvs = [["--help"]] + [[name, "--help"] for name in _commands()]
    r = subprocess.run([sys.executable, "-c", _IMPORTS_AFTER_HELP, json.dumps(argvs)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout.strip().splitlines()[-1]) == []
