"""The error types a caller can catch.

Every error teapluck raises on purpose derives from :class:`TeapluckError`,
through one of a few families, so a caller (a CLI, a script driving a run)
can tell bad configuration from a bad log, a broken link, a device that
misbehaves, an unusable vision model or bad input data without knowing each
module's own class.
"""
from __future__ import annotations


class TeapluckError(Exception):
    """Base of every error teapluck raises on purpose."""


class ConfigError(TeapluckError, ValueError):
    """A configuration value (or an option standing for one) is not usable;
    the message names the key and the allowed range."""


class LogError(TeapluckError):
    """A log cannot be read, written or used as asked."""


class LinkError(TeapluckError):
    """The link to a device (serial port, pty, socket) failed or is taken."""


class DeviceError(TeapluckError):
    """A device (finger, camera) refused, failed or answered wrongly."""


class VisionModelError(TeapluckError):
    """A vision model file cannot be loaded or does not fit."""


class DataError(TeapluckError):
    """Input data (an image, a tile folder, a data set) is not usable."""


__all__ = ["TeapluckError", "ConfigError", "LogError", "LinkError", "DeviceError",
           "VisionModelError", "DataError"]
