# Temporal2: stereo + temporal, learnable decoder.
base: ../base.yaml
model:
  decoder: learnable
loss:
  temporal: true
