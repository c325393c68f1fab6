# Baseline: stereo only, bilinear (released FCN) decoder.
base: ../base.yaml
loss:
  temporal: false
