"""featrecon.training"""
