"""Frame sources behind one interface: files, folders, videos, pairs, bags, simulator, cameras."""

from .base import Source
from .opener import open_source, register_scheme, scheme_names

__all__ = ["Source", "open_source", "register_scheme", "scheme_names"]
