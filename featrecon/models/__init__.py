"""featrecon.models"""
