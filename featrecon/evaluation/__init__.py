"""featrecon.evaluation"""
