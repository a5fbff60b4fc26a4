"""Dual-valve EHES test-rig controller."""

from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("ehes-rig")
except PackageNotFoundError:  # running from a source tree without install
    __version__ = "0.0.0+src"
