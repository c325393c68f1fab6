"""User-facing errors: the CLI prints them as one line and exits non-zero."""


class FeatreconError(Exception):
    """An error caused by user input (config, data, checkpoint, plugin).

    The message must name the file or key and say what was expected. The CLI prints
    ``error: <message>`` and exits with status 2, without a traceback unless ``--debug``.
    """


class ConfigError(FeatreconError):
    """Invalid configuration: unknown key, wrong type, bad value."""


class DataError(FeatreconError):
    """Missing, unreadable or inconsistent data files."""


class CheckpointError(FeatreconError):
    """A checkpoint that cannot be read or does not fit the model."""


class PluginError(FeatreconError):
    """Unknown plugin name or a plugin that failed to build."""
