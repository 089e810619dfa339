"""One error model for the whole toolkit: every deliberate failure is a ``WaterlineError``."""


class WaterlineError(Exception):
    """Base of every error waterline raises on purpose (bad input, bad config, bad file)."""


class ConfigError(WaterlineError):
    """A configuration file or value is invalid."""


class RecordingError(WaterlineError):
    """An MCAP recording is missing, not MCAP, truncated or breaks the recording contract."""


class DecodeError(WaterlineError):
    """A wire unit could not be decoded (streaming decoders count these instead of raising)."""


class FrameError(WaterlineError):
    """A modem frame or message is malformed, forged or inconsistent."""
