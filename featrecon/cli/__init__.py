"""``featrecon <command>``: one module per built-in command in this package, plus plugin commands.

Each built-in command module (listed in :data:`COMMANDS`) defines ``NAME``, ``HELP``,
``add_arguments(parser)`` and ``run(args) -> int``. After them come the commands that plugins
register through the ``featrecon_register_commands`` hook (:mod:`featrecon.plugins`): the
registry holds ``factory()`` -> an object or module with ``HELP``, ``add_arguments(parser)``
and ``run(args) -> int``; the factory is called only here, while the parser is built. A plugin
command whose name a built-in already has, whose factory raises, or whose object lacks one of
those attributes is skipped with one line ``warning: plugin command NAME (DISTRIBUTION): reason``
on stderr; the others still work. Every command, built-in or plugin, also gets
``--set key=value`` (config overrides) and ``--debug`` (show tracebacks), and the same error
handling: user errors (:class:`featrecon.errors.FeatreconError`) and OS errors (unwritable
output, disk full) print one line ``error: ...`` and exit with status 2; a closed stdout pipe
(``featrecon plugins | head``) ends the command quietly (1).
"""
from __future__ import annotations

import argparse
import difflib
import importlib
import os
import shlex
import sys

from featrecon import __version__
from featrecon.errors import FeatreconError
from featrecon.plugins import load_plugins

# Module names under featrecon.cli, in the order shown by --help.
COMMANDS = [
    "config_cmd",
    "plugins_cmd",
    "synth",
    "train",
    "eval_depth",
    "eval_vo",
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


def _example(command) -> str | None:
    """The ``--help`` epilog: the command's ``EXAMPLE`` line, if it has one."""
    example = getattr(command, "EXAMPLE", "")
    return f"example:\n  {example}" if example else None


def builtin_commands() -> list:
    """The built-in command modules of :data:`COMMANDS` that this build has, in order."""
    mods = []
    for mod_name in COMMANDS:
        try:
            mods.append(importlib.import_module(f"featrecon.cli.{mod_name}"))
        except ModuleNotFoundError as exc:
            if exc.name == f"featrecon.cli.{mod_name}":
                continue  # command not part of this build
            raise
    return mods


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="featrecon",
        description="Self-supervised depth and VO from stereo video with pluggable feature reconstruction losses.",
    )
    parser.add_argument("--debug", action="store_true", help="show full tracebacks on errors")
    parser.add_argument("--version", action="version", version=f"featrecon {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for mod in builtin_commands():
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP, epilog=_example(mod),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        mod.add_arguments(p)
        _add_common(p)
        p.set_defaults(_run=mod.run)
    _add_plugin_commands(sub)
    return parser


_COMMAND_ATTRS = ("HELP", "add_arguments", "run")


def resolve_plugin_command(entry, taken) -> tuple[object | None, str | None]:
    """``(command object, None)`` for a registered command entry, or ``(None, why it is skipped)``.

    ``taken``: the names already in use (the built-in commands). Calls ``entry.factory()``.
    """
    if entry.name in taken:
        return None, "name already used by a built-in command"
    try:
        obj = entry.factory()
    except Exception as exc:  # a broken plugin must not break the other commands
        return None, f"factory raised {type(exc).__name__}: {' '.join(str(exc).split())}"
    missing = [a for a in _COMMAND_ATTRS if not hasattr(obj, a)]
    if missing:
        return None, f"factory returned {type(obj).__name__} without {', '.join(missing)}"
    not_callable = [a for a in ("add_arguments", "run") if not callable(getattr(obj, a))]
    if not_callable:
        return None, f"factory returned {type(obj).__name__} whose {', '.join(not_callable)} is not callable"
    return obj, None


def find_command(name: str):
    """The command called ``name``: a built-in command module, or the object a plugin registered.

    ConfigError for an unknown name, PluginError for a registered command that is unusable.
    """
    from featrecon.errors import ConfigError, PluginError

    builtin = builtin_commands()
    for mod in builtin:
        if mod.NAME == name:
            return mod
    registry = load_plugins(warn=False).commands
    if name not in registry:
        known = sorted([m.NAME for m in builtin] + registry.names())
        close = difflib.get_close_matches(name, known, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError(f"unknown command {name!r}{hint}; known: {', '.join(known)}")
    entry = registry.get(name)
    obj, problem = resolve_plugin_command(entry, {m.NAME for m in builtin})
    if problem:
        raise PluginError(f"command {name!r} ({entry.source}): {problem}")
    return obj


def run_command(name: str, argv: list[str]) -> int:
    """Run ``featrecon NAME ARGV...`` in this process and return its status.

    Unlike :func:`main`, errors propagate to the caller (e.g. a pipeline step that runs a
    registered command to build an artefact); bad arguments are a one-line ConfigError after
    argparse's own message on stderr.
    """
    from featrecon.errors import ConfigError

    obj = find_command(name)
    p = argparse.ArgumentParser(prog=f"featrecon {name}", description=str(obj.HELP))
    obj.add_arguments(p)
    _add_common(p)
    argv = [str(a) for a in argv]
    try:
        args = p.parse_args(argv)
    except SystemExit as exc:
        if exc.code:
            raise ConfigError(f"featrecon {name} {shlex.join(argv)}: invalid arguments") from None
        return 0
    return int(obj.run(args) or 0)


def _add_plugin_commands(sub) -> None:
    """Add the commands registered through ``featrecon_register_commands``, skipping bad ones."""
    taken = set(sub.choices)  # the built-in commands
    for entry in load_plugins(warn=False).commands.entries():
        def skip(reason: str) -> None:
            print(f"warning: plugin command {entry.name} ({entry.source}): {reason}", file=sys.stderr)

        obj, problem = resolve_plugin_command(entry, taken)
        if problem:
            skip(problem)
            continue
        help_text = str(obj.HELP)
        p = sub.add_parser(entry.name, help=help_text, description=help_text, epilog=_example(obj),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        try:
            obj.add_arguments(p)
            _add_common(p)
        except Exception as exc:  # e.g. an option clashing with --set/--debug: drop the half-built command
            sub._name_parser_map.pop(entry.name, None)
            sub._choices_actions[:] = [a for a in sub._choices_actions if a.dest != entry.name]
            skip(f"add_arguments raised {type(exc).__name__}: {' '.join(str(exc).split())}")
            continue
        p.set_defaults(_run=obj.run)
        taken.add(entry.name)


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
