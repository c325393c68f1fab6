# Full-FeatDepth: Full-NYUv2 with the FeatDepth auto-encoder feature (featrecon_plugins/featdepth, trained
# beforehand on the training images by featrecon train-featdepth) instead of the NYUv2 descriptor.
#   featrecon train --config configs/rows/plus/full_featdepth.yaml --set feature.weights=RUN_DIR/latest.pt
base: ../full_nyuv2.yaml
feature:
  name: featdepth
