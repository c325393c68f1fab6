"""``featrecon <command>``: one module per command in this package.

Each command module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and
``run(args) -> int``. Every command also gets ``--set key=value`` (config overrides)
and ``--debug`` (show tracebacks). User errors (:class:`featrecon.errors.FeatreconError`)
and OS errors (unwritable output, disk full) print one line ``error: ...`` and exit with
status 2; a closed stdout pipe (``featrecon plugins | head``) ends the command quietly (1).
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys

from featrecon.errors import FeatreconError

# Module names under featrecon.cli, in the order shown by --help.
COMMANDS = [
    "config_cmd",
    "plugins_cmd",
    "synth",
    "train",
    "eval_depth",
    "eval_vo",
    "train_descriptor",
    "export_pseudo_gt",
    "match",
    "ablate",
    "prepare",
]


def _add_common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config value, e.g. --set train.steps=1000 (repeatable)")
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                   help="show full tracebacks on errors")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="featrecon",
        description="Self-supervised depth and VO from stereo video with pluggable feature reconstruction losses.",
    )
    parser.add_argument("--debug", action="store_true", help="show full tracebacks on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod_name in COMMANDS:
        try:
            mod = importlib.import_module(f"featrecon.cli.{mod_name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"featrecon.cli.{mod_name}":
                continue  # command not part of this build
            raise
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        _add_common(p)
        p.set_defaults(_run=mod.run)
    return parser


def _one_line(exc: BaseException) -> str:
    """The user-facing message of ``exc`` on one line.

    An error raised in a DataLoader worker reaches the main process re-wrapped, its message
    holding the worker's whole traceback; the original message is its last line
    (``featrecon.errors.DataError: <message>``).
    """
    text = str(exc).strip()
    if "\nOriginal Traceback" in text:
        last = text.splitlines()[-1].strip()
        prefix = f"{type(exc).__module__}.{type(exc).__qualname__}: "
        text = last[len(prefix):] if last.startswith(prefix) else last.split(": ", 1)[-1]
    return " ".join(text.split()) or type(exc).__name__


def _os_error_line(exc: OSError) -> str:
    if exc.filename is not None:
        return f"{exc.filename}: {exc.strerror or exc}"
    return " ".join(str(exc).split()) or type(exc).__name__


def _close_progress_bars() -> None:
    """End any progress bar left open by the failed command, so ``error:`` starts its own line."""
    tqdm_mod = sys.modules.get("tqdm")
    for bar in list(getattr(getattr(tqdm_mod, "tqdm", None), "_instances", ())):
        try:
            bar.close()
        except Exception:  # a bar in an odd state must not hide the error itself
            pass


def _silence_stdout() -> None:
    """After a broken pipe: send further output (and the exit flush) to /dev/null."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError, AttributeError):
        pass


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 0
    debug = bool(getattr(args, "debug", False))
    from featrecon.runtime import configure_cpu

    configure_cpu()  # CPU speed: denormals flushed, no page faults per step (featrecon/runtime.py)
    saved_argv = sys.argv
    sys.argv = ["featrecon", *argv]  # what run directories record as the command line
    try:
        rc = args._run(args)
        sys.stdout.flush()
    except BrokenPipeError:  # e.g. `featrecon plugins | head`: the reader left; stop quietly
        _silence_stdout()
        return 1
    except FeatreconError as exc:
        if debug:
            raise
        _close_progress_bars()
        print(f"error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except OSError as exc:  # unwritable output, disk full, missing file outside the checked paths
        if debug:
            raise
        _close_progress_bars()
        print(f"error: {_os_error_line(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        _close_progress_bars()
        print("interrupted", file=sys.stderr)
        return 130
    finally:
        sys.argv = saved_argv
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
