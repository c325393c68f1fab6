"""featrecon.ablation: the paper's ablation rows as runs, and the comparison report."""
