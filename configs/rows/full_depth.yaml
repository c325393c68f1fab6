# Full-Depth: stereo + temporal + depth-decoder feature loss.
base: ../base.yaml
model:
  decoder: learnable
loss:
  temporal: true
feature:
  name: depth_decoder
