"""``featrecon <command>``: one module per built-in command in this package, plus plugin commands.

Every command comes from the ``featrecon_register_commands`` hook's registry
(:mod:`featrecon.plugins`): featrecon's own (:mod:`featrecon.cli.builtin`, one module each with
``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``) first, then the plugins'.
The registry holds ``factory()`` -> an object or module with ``HELP``, ``add_arguments(parser)``
and ``run(args) -> int``; the factory is called while the parser is built. A plugin command
whose name a built-in already has, whose factory raises, or whose object lacks one of those
attributes is skipped with one line ``warning: plugin command NAME (DISTRIBUTION): reason`` on
stderr; the others still work. Every command, built-in or plugin, also gets
``--set key=value`` (config overrides) and ``--debug`` (show tracebacks), and the same error
handling: a malformed command line, user errors (:class:`featrecon.errors.FeatreconError`) and OS
errors (unwritable output, disk full) print one line ``error: ...`` and exit with status 2; ``--set``
is refused by a command that declares ``TAKES_SET = False``, and ``--device`` is checked
(:func:`featrecon.runtime.torch_device`) before any command runs; a closed stdout pipe
(``featrecon plugins | head``) ends the command quietly (1).
"""
from __future__ import annotations

import argparse
import os
import sys

from featrecon import __version__
from featrecon.commands import SHADOWED, OneLineParser, UsageError, add_common_arguments, help_epilog, resolve_command
from featrecon.errors import ConfigError, FeatreconError
from featrecon.plugins import plugin_context
from featrecon.runtime import configure_cpu, torch_device


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="featrecon",
        description="Self-supervised depth and VO from stereo video with pluggable feature reconstruction losses.",
    )
    parser.add_argument("--debug", action="store_true", help="show full tracebacks on errors")
    parser.add_argument("--version", action="version", version=f"featrecon {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    _add_commands(sub)
    return parser


def _add_commands(sub) -> None:
    """Add every registered command (featrecon's own first), skipping and warning about bad ones."""
    registry = plugin_context().commands
    for entry in registry.shadowed:
        print(f"warning: plugin command {entry.name} ({entry.source}): {SHADOWED}", file=sys.stderr)
    for entry in registry.entries():
        def skip(reason: str) -> None:
            print(f"warning: plugin command {entry.name} ({entry.source}): {reason}", file=sys.stderr)

        obj, problem = resolve_command(entry)
        if problem:
            skip(problem)
            continue
        help_text = str(obj.HELP)
        p = sub.add_parser(entry.name, help=help_text, description=help_text, epilog=help_epilog(obj),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        try:
            obj.add_arguments(p)
            add_common_arguments(p, getattr(obj, "SET_HELP", None))
        except Exception as exc:  # e.g. an option clashing with --set/--debug: drop the half-built command
            sub._name_parser_map.pop(entry.name, None)
            sub._choices_actions[:] = [a for a in sub._choices_actions if a.dest != entry.name]
            skip(f"add_arguments raised {type(exc).__name__}: {' '.join(str(exc).split())}")
            continue
        p.set_defaults(_run=obj.run, _takes_set=bool(getattr(obj, "TAKES_SET", True)))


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


def _check_common(args) -> None:
    """What every command's input goes through before it runs: ``--set`` only where the command
    reads it (``TAKES_SET``, default true), and ``--device`` naming a device torch can use here."""
    if args.overrides and not args._takes_set:
        raise ConfigError(f"--set {args.overrides[0]}: featrecon {args.command} takes no config overrides")
    if getattr(args, "device", None) is not None:
        torch_device(args.device, "--device")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError as exc:  # a malformed command line: one line, as for any bad input
        if "--debug" in argv:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if not getattr(args, "command", None):
        parser.print_help()
        return 0
    debug = bool(getattr(args, "debug", False))
    configure_cpu()  # CPU speed: denormals flushed, no page faults per step (featrecon/runtime.py)
    saved_argv = sys.argv
    sys.argv = ["featrecon", *argv]  # what run directories record as the command line
    try:
        _check_common(args)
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
