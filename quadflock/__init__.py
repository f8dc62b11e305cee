"""quadflock: teams of Unitree A1 quadrupeds under HOCBF-DNMPC over Zenoh."""
from importlib import metadata as _metadata

try:
    __version__ = _metadata.version("quadflock")
except _metadata.PackageNotFoundError:  # a source tree on PYTHONPATH, not installed
    __version__ = "0+unknown"
