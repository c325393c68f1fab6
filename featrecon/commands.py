"""The command registry: every ``featrecon`` command, built-in or a plugin's, found by name.

A low module (stdlib, :mod:`featrecon.errors`, :mod:`featrecon.plugins`) so that the command
line (:mod:`featrecon.cli`), the ablation (artefact kind ``command``) and the demo can all run
a command without importing one another.

Every command, featrecon's own (registered by :mod:`featrecon.cli.builtin`) and a plugin's, comes
from the ``featrecon_register_commands`` hook's registry: ``factory()`` -> an object or module
with ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int`` (optionally ``EXAMPLE``, one
line shown under ``--help``, and ``SET_HELP``, the command's own help text for ``--set``);
:func:`resolve_command` calls it and checks the result. Every command also gets ``--set
key=value`` and ``--debug`` (:func:`add_common_arguments`).
"""
from __future__ import annotations

import argparse
import difflib
import math
import shlex

from featrecon.errors import ConfigError, PluginError
from featrecon.plugins import plugin_context

__all__ = ["SHADOWED", "resolve_command", "find_command", "run_command", "add_common_arguments", "help_epilog",
           "UsageError", "OneLineParser", "positive_int", "non_negative_int", "positive_float", "finite_float"]

#: why a plugin command named like one of featrecon's is skipped
SHADOWED = "name already used by a built-in command"

_COMMAND_ATTRS = ("HELP", "add_arguments", "run")


SET_HELP = "override a config value, e.g. --set train.steps=1000 (repeatable)"


class UsageError(ConfigError):
    """A command line argparse refuses (unknown flag, missing or malformed value)."""


class OneLineParser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are a :class:`UsageError` (one line ``error: ...``, exit 2, from
    the command line's handler) instead of a usage block and ``SystemExit``."""

    def error(self, message: str):
        raise UsageError(f"{self.prog}: {message.removeprefix('argument ')}")


def _number(kind, text: str, ok, expected: str):
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
    if not ok(value):
        raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1 (batch sizes, counts, frame steps)."""
    return _number(int, text, lambda v: v >= 1, "an integer >= 1")


def non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0 (seeds, worker counts where 0 means auto)."""
    return _number(int, text, lambda v: v >= 0, "an integer >= 0")


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (depths, lengths, intervals)."""
    return _number(float, text, lambda v: math.isfinite(v) and v > 0, "a finite number > 0")


def finite_float(text: str) -> float:
    """argparse type: a finite number (no inf / nan)."""
    return _number(float, text, math.isfinite, "a finite number")


def add_common_arguments(p: argparse.ArgumentParser, set_help: str | None = None) -> None:
    """``--set KEY=VALUE`` (config overrides; ``set_help``: a command's own text for it) and ``--debug``,
    which every command has."""
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help=set_help or SET_HELP)
    p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                   help="show full tracebacks on errors")


def help_epilog(command) -> str | None:
    """The ``--help`` epilog: the command's ``EXAMPLE`` line, if it has one."""
    example = getattr(command, "EXAMPLE", "")
    return f"example:\n  {example}" if example else None


def resolve_command(entry) -> tuple[object | None, str | None]:
    """``(command object, None)`` for a registered command entry, or ``(None, why it is unusable)``.

    Calls ``entry.factory()`` and checks the result.
    """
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
    """The command called ``name``: the object (or module) its registry entry's factory returns.

    ConfigError for an unknown name, PluginError for a registered command that is unusable.
    """
    registry = plugin_context().commands
    if name not in registry:
        known = registry.names()
        close = difflib.get_close_matches(name, known, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ConfigError(f"unknown command {name!r}{hint}; known: {', '.join(known)}")
    entry = registry.get(name)
    obj, problem = resolve_command(entry)
    if problem:
        raise PluginError(f"command {name!r} ({entry.source}): {problem}")
    return obj


def run_command(name: str, argv: list[str]) -> int:
    """Run ``featrecon NAME ARGV...`` in this process and return its status.

    Unlike :func:`featrecon.cli.main`, errors propagate to the caller (e.g. a pipeline step that
    runs a registered command to build an artefact); bad arguments are a one-line ConfigError
    after argparse's own message on stderr.
    """
    obj = find_command(name)
    p = argparse.ArgumentParser(prog=f"featrecon {name}", description=str(obj.HELP))
    obj.add_arguments(p)
    add_common_arguments(p, getattr(obj, "SET_HELP", None))
    argv = [str(a) for a in argv]
    try:
        args = p.parse_args(argv)
    except SystemExit as exc:
        if exc.code:
            raise ConfigError(f"featrecon {name} {shlex.join(argv)}: invalid arguments") from None
        return 0
    return int(obj.run(args) or 0)
