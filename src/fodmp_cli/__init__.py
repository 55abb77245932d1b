"""fodmp: Fast One-step Diffusion of Movement Primitives, as a command-line pipeline."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("fodmp")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"
