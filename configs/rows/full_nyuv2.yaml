# Full-NYUv2: stereo + temporal + NYUv2 descriptor feature loss (the paper's best row).
base: ../base.yaml
loss:
  temporal: true
feature:
  name: weerasekera_nyuv2
