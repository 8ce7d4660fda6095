"""The one exception base class; entry points turn it into a one-line error."""


class SlamError(Exception):
    """Anything asv-slam reports to a user as a plain error (bad config, unreadable recording)."""


class ConfigError(SlamError):
    """A configuration file is missing, unreadable or invalid."""


class RecordingError(SlamError):
    """A recording is missing, unreadable or of an unknown format."""


class DaemonError(SlamError):
    """The daemon cannot go on (its estimator process failed or ended)."""
