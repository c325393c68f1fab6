# Depth Feat.: stereo + feature loss on the depth decoder's own 32-channel features.
base: ../base.yaml
model:
  decoder: learnable
loss:
  temporal: false
feature:
  name: depth_decoder
