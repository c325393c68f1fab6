# `make demo-long`: `make demo` with the main job trained three times as long (1500 steps; the
# descriptor, data and everything else as configs/demo.yaml, whose prerequisites it inherits).
# The 500 steps of `make demo` keep it near 10 minutes, and its VO follows only part of sequence
# 04's turn; at 1500 the held-out yaw follows the truth (docs/results.md, make demo). The main job
# takes 15-18 minutes on 2 cores; `make demo-long` from a fresh clone took 23.4 min with the install
# (2026-12-24; renders are cached, so after `make demo` it skips the rendering). Output: runs/demo_long.
base: demo.yaml
train:
  steps: 1500
