# KITTI Feat.: stereo + Weerasekera descriptor trained on KITTI pseudo ground truth
# (recipe: configs/recipes/kitti_feat.md). --set feature.weights=RUN/latest.pt
base: ../base.yaml
loss:
  temporal: false
feature:
  name: weerasekera_kitti
