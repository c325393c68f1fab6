# Full-NYUv2 + SSIM: the image term with the 0.85 SSIM (3x3) + 0.15 L1 error instead of L1.
base: ../full_nyuv2.yaml
loss:
  terms: {ir: 0, ssim_l1: 1}
