"""Built-in feature plugins of featrecon (the ``featrecon_plugins`` package).

Each module is registered through the ``featrecon`` entry-point group in
``pyproject.toml``, exactly as a third-party plugin would be.
"""
