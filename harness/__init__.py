"""ARM-FM benchmark harness: Language-Aligned Reward Machines written by foundation models."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("armfm-harness")
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"
