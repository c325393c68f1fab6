"""Registers the depth-VO task (:class:`featrecon.training.trainer.DepthVOTask`, what ``featrecon
train`` runs) through ``featrecon_register_tasks``, the door a third party's tasks use.

A hook module: it imports no torch; the task is imported when a run builds it.
"""
from __future__ import annotations

from featrecon.plugins.hookspecs import hookimpl


def _depth_vo(cfg):
    from featrecon.training.trainer import DepthVOTask  # lazy: torch only when a run builds the task

    return DepthVOTask(cfg)


@hookimpl
def featrecon_register_tasks(registry) -> None:
    registry.add("depth_vo", _depth_vo, description="depth + VO with the stereo, temporal and feature losses "
                                                    "(featrecon train; config sections model, loss, feature, train)")
