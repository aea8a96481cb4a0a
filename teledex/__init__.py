"""teledex: hardware-agnostic teleoperation and synchronized demonstration recording.

The import root for every subpackage: ``teledex.cli``, ``teledex.hardware``,
``teledex.retarget``, ``teledex.sync``, ``teledex.storage``, ``teledex.presets``.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("open-teledex")
except PackageNotFoundError:  # running from a source tree that was never installed
    __version__ = "0.0.0+unknown"

__all__ = ["__version__"]
