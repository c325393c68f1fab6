"""featrecon benchmarks: each module exposes main() -> dict of results measured in one run."""
