# Baseline2: stereo only, learnable up-sampling decoder (32-channel feature map).
base: ../base.yaml
model:
  decoder: learnable
loss:
  temporal: false
