# Full-NYUv2 + auto-masking, with the paper's L1 error: the minimum reprojection also competes
# with the unwarped live views, so pixels that do not move (static frames, objects moving with
# the camera) drop out. Auto-masking is defined on the minimum, so this row has it too; the
# + min. reproj. row is the one without the mask.
base: ../full_nyuv2.yaml
loss:
  terms: {ir: 0, automask: 1}
  options: {automask: {error: l1}}
