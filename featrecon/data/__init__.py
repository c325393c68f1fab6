"""Datasets, file formats and the synthetic renderer. Batch schema: :mod:`featrecon.data.schema`."""
