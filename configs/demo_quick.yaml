# `make demo-quick`: `make demo` with a third of the main job's training (500 steps; the descriptor,
# data and everything else as configs/demo.yaml, whose prerequisites it inherits), for a CPU on which
# the demo's 1500 steps take too long. Its depth grid shows the road and the near boxes, but its VO
# follows little of sequence 04's turn (docs/results.md, make demo). Output: runs/demo_quick.
base: demo.yaml
train:
  steps: 500
