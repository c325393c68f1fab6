"""Artefact kind ``command``: build an artefact by running a registered ``featrecon`` command.

The suite names the command and what to pass it (:mod:`featrecon.ablation.suite`); the
command runs in this process (the step's own, :func:`featrecon.commands.run_command`) with its run
folder ``OUT/deps/<name>`` as ``--out``::

    featrecon COMMAND --out OUT/deps/<name> [--config CONFIG] [--data-root <output of DATA>] ARGS...
        --set train.device=<suite device> [--set S ...] [--resume]

``--resume`` is passed when ``resume`` is on and the folder already holds ``output`` (an
interrupted training continues from its checkpoint); with ``resume: false`` the folder is
rebuilt from scratch. The step succeeds when the command returns 0 and ``output`` exists.
"""
from __future__ import annotations

import shlex
import shutil

from featrecon.ablation.log import log_event
from featrecon.ablation.planner import artifact_output, dep_dir
from featrecon.ablation.suite import Suite
from featrecon.commands import run_command
from featrecon.errors import FeatreconError

__all__ = ["command_argv", "build_command_artifact"]


def command_argv(suite: Suite, out, name: str) -> list[str]:
    """The arguments (after the command name) that build artefact ``name``."""
    o = suite.artifacts[name].options
    folder = dep_dir(out, name)
    argv = ["--out", str(folder)]
    if o["config"]:
        argv += ["--config", str(o["config"])]
    if o["data"]:
        argv += ["--data-root", str(artifact_output(suite, out, o["data"]).resolve())]
    argv += list(o["args"])
    for s in [f"train.device={suite.device}", *o["set"]]:
        argv += ["--set", s]
    if o["resume"] and (folder / o["output"]).exists():
        argv.append("--resume")
    return argv


def build_command_artifact(suite: Suite, out, name: str) -> dict | None:
    """Run the artefact's command; its info for ``artifact.json``, or None when the command did not finish."""
    o = suite.artifacts[name].options
    folder = dep_dir(out, name)
    if not o["resume"] and folder.exists():
        shutil.rmtree(folder)
    argv = command_argv(suite, out, name)
    sid = f"dep/{name}"
    log_event(out, sid, "command_resume" if "--resume" in argv else "command_start", command=o["command"],
              argv=argv)
    rc = run_command(o["command"], argv)
    if rc != 0:
        log_event(out, sid, "command_unfinished", rc=rc)
        return None
    output = artifact_output(suite, out, name)
    if not output.exists():
        raise FeatreconError(f"{sid}: featrecon {o['command']} {shlex.join(argv)} finished without writing "
                             f"{output} (artifacts.{name}.output)")
    info = {"command": o["command"], "argv": argv}
    if o["data"]:
        info["data"] = str(artifact_output(suite, out, o["data"]))
    return info
