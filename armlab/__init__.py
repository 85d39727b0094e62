"""armlab: a lab dashboard for the flexible arm and the Chula 2 SCARA."""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("armlab")
except PackageNotFoundError:  # running from a source tree without installing
    __version__ = "0.0.0+source"
