# Full-NYUv2 + minimum reprojection alone: per pixel, the better of the stereo and the temporal
# view instead of their sum, with the paper's L1 error (SSIM is the + SSIM row's option).
base: ../full_nyuv2.yaml
loss:
  terms: {ir: 0, min_reprojection: 1}
  options: {min_reprojection: {error: l1}}
