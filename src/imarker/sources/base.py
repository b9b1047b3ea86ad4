"""The one interface every frame source implements, and the URI-like opener.

A source is an iterable of :class:`imarker.types.Frame`; it is opened from a string (OpenCV's
``create_capture`` is the model) and closed with :meth:`Source.close` or a ``with`` block.

Schemes (``sim:``, ``uvc:``, ``realsense:``, ``ids:``, ``pair:``) are looked up in a table of
``"module:function"`` entries and imported only when used, so a missing camera driver costs
nothing until that camera is asked for. Plain paths open image files, folders and videos
(:mod:`imarker.sources.files`) and ROS bags (:mod:`imarker.sources.bag`).
"""

from __future__ import annotations

import importlib
import logging
import time
from abc import ABC, abstractmethod
from typing import Any, Callable, Iterator, Sequence

from ..types import CameraIntrinsics, Frame, ImarkerError

log = logging.getLogger("imarker")
__all__ = [
    "Source",
    "open_source",
    "register_scheme",
    "scheme_names",
    "missing_extra",
]


class Source(ABC):
    """An iterable of frames (or frame pairs) with a name and optional device intrinsics.

    Subclasses implement :meth:`_frames`; iteration measures how long each frame took to arrive
    and stores it as ``Frame.acquisition_ms`` unless the source measured it itself.
    """

    #: True when each Frame carries ``second`` (a dual-vision pair).
    is_pair: bool = False

    def __init__(self, name: str) -> None:
        self.name = name
        #: Intrinsics the device reports (RealSense, simulator); None when unknown.
        self.intrinsics: CameraIntrinsics | None = None
        self._closed = False
        self._lost: list[str] = []

    @property
    def lost(self) -> list[str]:
        """One line per input frame that could not be read (unreadable file, corrupt video frame).

        Sources with several frames skip such a frame, log a warning naming it and go on, so
        the good frames are all processed; front ends report the count and exit non-zero.
        """
        return list(self._lost)

    def _lose(self, what: str) -> None:
        self._lost.append(what)
        log.warning("%s", what)

    @abstractmethod
    def _frames(self) -> Iterator[Frame]:
        """Yield frames in order; raise ImarkerError for unreadable input."""

    def __len__(self) -> int:
        """Number of frames when known in advance; live sources raise TypeError."""
        n = self.length
        if n is None:
            raise TypeError(f"source {self.name!r} has no known length (live or streamed)")
        return n

    @property
    def length(self) -> int | None:
        """Frames in the source when known in advance, else None."""
        return None

    def __iter__(self) -> Iterator[Frame]:
        gen = self._frames()
        while True:
            t0 = time.perf_counter()
            try:
                frame = next(gen)
            except StopIteration:
                return
            if frame.acquisition_ms == 0.0:
                frame.acquisition_ms = (time.perf_counter() - t0) * 1000.0
            yield frame

    def close(self) -> None:
        """Release files and devices; safe to call twice."""
        self._closed = True

    def __enter__(self) -> "Source":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"


#: scheme -> "module:function" taking (rest_of_uri: str, options: dict) and returning a Source.
_SCHEMES: dict[str, str | Callable[[str, dict[str, Any]], Source]] = {
    "sim": "imarker.sim.source:open_sim_source",
    "uvc": "imarker.sources.uvc:open_uvc_source",
    "realsense": "imarker.sources.realsense:open_realsense_source",
    "ids": "imarker.sources.ids:open_ids_source",
    "pair": "imarker.sources.pair:open_pair_uri",
    "polarizer": "imarker.sources.polarization:open_polarizer_uri",
}


def register_scheme(name: str, factory: str | Callable[[str, dict[str, Any]], Source]) -> None:
    """Make ``name:...`` strings open with ``factory`` (a callable or ``"module:function"``)."""
    if not name.isidentifier():
        raise ImarkerError(f"scheme name must be an identifier, got {name!r}")
    _SCHEMES[name.lower()] = factory


def scheme_names() -> list[str]:
    return sorted(_SCHEMES)


def _resolve(factory: str | Callable[[str, dict[str, Any]], Source]) -> Callable[[str, dict[str, Any]], Source]:
    if callable(factory):
        return factory
    module, _, func = factory.partition(":")
    return getattr(importlib.import_module(module), func)


def missing_extra(package: str, extra: str, what: str) -> ImarkerError:
    """The error raised when an optional driver is not installed."""
    return ImarkerError(f"{what} needs the '{package}' package; install with pip install 'imarker[{extra}]'")


def _split_scheme(spec: str) -> tuple[str, str] | None:
    head, sep, rest = spec.partition(":")
    # "C:\\..." on Windows and plain paths have no registered scheme.
    if sep and head.lower() in _SCHEMES:
        return head.lower(), rest
    return None


def open_source(spec: str | Sequence[str], **options: Any) -> Source:
    """Open a source from a URI-like string or a list of them.

    Parameters
    ----------
    spec : str or sequence of str
        One of: an image file, a folder of images (sorted by name), a video file, a ROS bag
        (``.mcap``, ``.db3``, ``.bag`` or a bag folder; ``topic=`` option), a scheme URI
        (``sim:setup=dynamic,frames=60``, ``uvc:0``, ``realsense:``, ``ids:SERIAL``,
        ``pair:uvc:0,uvc:1``), or a list of image files (a sequence).
        With ``pair=True``, exactly two specs give a synchronized pair (dual vision).
    options
        ``pair`` (bool): combine two specs into a pair source; ``topic`` (str): bag image topic;
        ``resize_second`` (bool): resize the second view of a pair to the first's size.

    Raises
    ------
    ImarkerError
        On a missing file, an unknown scheme, or a missing driver (with the install hint).
    """
    from . import files

    pair = bool(options.pop("pair", False))
    resize = bool(options.pop("resize_second", False))
    if isinstance(spec, (str, bytes)) or hasattr(spec, "__fspath__"):
        specs = [str(spec)]
    else:
        specs = [str(s) for s in spec]
    if not specs:
        raise ImarkerError("no source given; pass an image, folder, video, bag or URI such as sim:")
    if pair:
        if len(specs) != 2:
            raise ImarkerError(
                f"a dual-vision pair needs exactly two sources (first, second view), got {len(specs)}"
            )
        from .pair import PairSource

        return PairSource(open_source(specs[0], **options), open_source(specs[1], **options), resize_second=resize)
    if len(specs) > 1:
        return files.ImageListSource(specs)
    one = specs[0]
    scheme = _split_scheme(one)
    if scheme is not None:
        name, rest = scheme
        factory = _resolve(_SCHEMES[name])
        return factory(rest, options)
    return files.open_path(one, options)


def parse_options(text: str, allowed: dict[str, Callable[[str], Any]], what: str) -> dict[str, Any]:
    """Parse ``key=value,key=value`` URI options, converting each with ``allowed[key]``.

    Raises ImarkerError on an unknown key (listing the valid ones) or a bad value.
    """
    out: dict[str, Any] = {}
    text = text.strip()
    if not text:
        return out
    for item in text.split(","):
        key, sep, value = item.partition("=")
        key = key.strip().replace("-", "_")
        if not sep:
            raise ImarkerError(f"{what} option {item!r} must be key=value; valid keys: {', '.join(allowed)}")
        if key not in allowed:
            raise ImarkerError(f"unknown {what} option {key!r}; valid keys: {', '.join(allowed)}")
        try:
            out[key] = allowed[key](value.strip())
        except (TypeError, ValueError) as exc:
            raise ImarkerError(f"{what} option {key}={value!r} is invalid: {exc}") from None
    return out
