# Shared base of the paper's rows: only what differs from featrecon's typed defaults
# (featrecon/config.py, which already follow the paper: 608x160, Adam 1e-3
# (0.9, 0.999, 1e-8), weights [1, 0.1, 10], lr decreased on plateau).
data:
  dataset: synthetic
train:
  batch_size: 8
