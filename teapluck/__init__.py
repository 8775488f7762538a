"""teapluck: the host runtime for the mechanically perceptible tea-plucking finger.

The subpackages live in the top-level folders of the source tree
(``vocab/``, ``drivers/``, ``vision/``, ``runtime/``, ``replays/``, ...);
this package only names the distribution and its version.
"""
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("teapluck")
except PackageNotFoundError:  # pragma: no cover - a source tree that was never installed
    __version__ = "0+unknown"
