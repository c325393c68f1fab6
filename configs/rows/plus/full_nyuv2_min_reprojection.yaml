# Full-NYUv2 + minimum reprojection: per pixel, the better of the stereo and the temporal view
# (SSIM + L1 error) instead of their sum.
base: ../full_nyuv2.yaml
loss:
  terms: {ir: 0, min_reprojection: 1}
