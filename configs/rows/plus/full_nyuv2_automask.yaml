# Full-NYUv2 + auto-masking: minimum reprojection that also competes with the unwarped live
# views, so pixels that do not move (static frames, objects moving with the camera) drop out.
base: ../full_nyuv2.yaml
loss:
  terms: {ir: 0, automask: 1}
