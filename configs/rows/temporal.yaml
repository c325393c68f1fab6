# Temporal: stereo + temporal, bilinear decoder (the default row of `featrecon train`).
# The paper fine-tunes it from Baseline: --set train.init_from=runs/baseline/latest.pt
base: ../base.yaml
loss:
  temporal: true
