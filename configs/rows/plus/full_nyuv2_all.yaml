# Full-NYUv2 + every option that fits its bilinear decoder: SSIM + L1 error, minimum
# reprojection over the views and auto-masking (the automask term does all three).
base: ../full_nyuv2.yaml
loss:
  terms: {ir: 0, automask: 1}
