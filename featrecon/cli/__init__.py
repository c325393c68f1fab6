"""``featrecon <command>``: one module per command in this package.

Each command module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and
``run(args) -> int``. Every command also gets ``--set key=value`` (config overrides)
and ``--debug`` (show tracebacks). User errors (:class:`featrecon.errors.FeatreconError`)
print one line ``error: ...`` and exit with status 2.
"""
from __future__ import annotations

import argparse
import importlib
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


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "command", None):
        parser.print_help()
        return 0
    debug = bool(getattr(args, "debug", False))
    try:
        rc = args._run(args)
    except FeatreconError as exc:
        if debug:
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return int(rc or 0)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
