"""The configs that ship with featrecon: the paper's rows (rows/), their deltas (rows/plus/), the
ablation suites (ablation/), the descriptor's (descriptor/) and recipes; installed as package
``featrecon_configs`` (see :func:`featrecon.config.packaged_configs`)."""
