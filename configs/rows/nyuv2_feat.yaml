# NYUv2 Feat.: stereo + Weerasekera descriptor trained with ground-truth depth and pose.
# --set feature.weights=RUN/latest.pt (from featrecon train-descriptor)
base: ../base.yaml
loss:
  temporal: false
feature:
  name: weerasekera_nyuv2
