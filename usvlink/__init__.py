"""usvlink: formation control and obstacle avoidance for ArduPilot boats over MAVLink and Zenoh."""
from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("usvlink")
except _metadata.PackageNotFoundError:  # a source tree run without installing it
    __version__ = "0+unknown"
