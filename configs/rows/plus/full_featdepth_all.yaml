# Full-FeatDepth + SSIM + L1 error, minimum reprojection and auto-masking (the automask term).
base: full_featdepth.yaml
loss:
  terms: {ir: 0, automask: 1}
