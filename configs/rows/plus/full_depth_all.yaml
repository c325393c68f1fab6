# Full-Depth + every option: automask (SSIM + L1, minimum reprojection, auto-masking) at the
# full resolution and at the learnable decoder's three coarser outputs (multiscale).
base: ../full_depth.yaml
model:
  scales: 4
loss:
  terms: {ir: 0, automask: 1, multiscale: 1}
  options: {multiscale: {combine: automask}}
