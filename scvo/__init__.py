"""scvo: the command line that ties `sequences`, `depth`, `training` and `vo` together.

The libraries know nothing of the CLI; everything here is a thin argument parser that calls them.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("scvo")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"
