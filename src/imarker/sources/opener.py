"""The URI-like opener: strings (and lists of them) to :class:`~imarker.sources.base.Source` objects.

Schemes (``sim:``, ``uvc:``, ``realsense:``, ``ids:``, ``pair:``, ``polarizer:``) are looked up in
a table of ``"module:function"`` entries and imported only when used, so a missing camera driver
costs nothing until that camera is asked for. Plain paths open image files, folders and videos
(:mod:`imarker.sources.files`) and ROS bags (:mod:`imarker.sources.bag`). The schemes that wrap
other sources (``pair:``, ``polarizer:``) are opened here, so that no source module imports the
opener back.
"""

from __future__ import annotations

import importlib
from typing import Any, Callable, Sequence

from ..types import ImarkerError
from . import files
from .base import Source
from .options import parse_options
from .pair import PAIR_OPTIONS, PairSource, split_pair_uri
from .polarization import POLARIZER_OPTIONS, PolarizedSource, make_tagger

__all__ = ["open_source", "register_scheme", "scheme_names", "open_pair_uri", "open_polarizer_uri"]

#: scheme -> "module:function" taking (rest_of_uri: str, options: dict) and returning a Source.
_SCHEMES: dict[str, str | Callable[[str, dict[str, Any]], Source]] = {
    "sim": "imarker.sim.source:open_sim_source",
    "uvc": "imarker.sources.uvc:open_uvc_source",
    "realsense": "imarker.sources.realsense:open_realsense_source",
    "ids": "imarker.sources.ids:open_ids_source",
    "pair": "imarker.sources.opener:open_pair_uri",
    "polarizer": "imarker.sources.opener:open_polarizer_uri",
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


def open_pair_uri(rest: str, options: dict[str, Any]) -> Source:
    """``pair:FIRST+SECOND[+max_skew_ms=..,sync=..,resize_second=..]`` (see :mod:`imarker.sources.pair`)."""
    a, b, opt_text = split_pair_uri(rest)
    opts = parse_options(opt_text, PAIR_OPTIONS, "pair")
    if not a.strip() or not b.strip():
        raise ImarkerError(f"pair: both sources must be non-empty, got {rest!r}")
    first = open_source(a.strip(), **options)
    try:
        second = open_source(b.strip(), **options)
    except ImarkerError:
        first.close()
        raise
    return PairSource(
        first, second, resize_second=opts.get("resize_second", False), sync=opts.get("sync", "auto"),
        max_skew_ms=opts.get("max_skew_ms", 15.0), queue_size=opts.get("queue", 4),
    )


def open_polarizer_uri(rest: str, options: dict[str, Any]) -> Source:
    """``polarizer:SOURCE+method=parity|auto|trigger,...`` (see :mod:`imarker.sources.polarization`)."""
    inner, sep, opt_text = rest.rpartition("+")
    if not sep:
        inner, opt_text = rest, ""
    if not inner.strip():
        raise ImarkerError(f"polarizer: needs a source, e.g. polarizer:uvc:0+method=parity; got {rest!r}")
    opts = parse_options(opt_text, POLARIZER_OPTIONS, "polarizer")
    tagger, method = make_tagger(opts)
    return PolarizedSource(open_source(inner.strip(), **options), tagger, method)
