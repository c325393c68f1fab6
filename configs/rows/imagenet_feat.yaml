# ImageNet Feat.: stereo + feature loss on ImageNet conv1 features.
# Needs local weights: --set feature.weights=PATH (a ResNet50-1by2 or torchvision ResNet-50 state dict).
base: ../base.yaml
loss:
  temporal: false
feature:
  name: imagenet_conv1
