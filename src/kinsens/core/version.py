"""The kinsens version (recorded in every generated kernel's header)."""

__version__ = "0.1.0"
