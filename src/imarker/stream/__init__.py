"""The tracked path of streams (``stream.tracking``): where to search each frame, and the search.

- :mod:`~imarker.stream.windows`: the pure geometry (marker windows, border strips, scales,
  packing);
- :mod:`~imarker.stream.tracker`: :class:`RoiTracker`, the markers carried from frame to frame
  and the :class:`SearchPlan` of each frame;
- :mod:`~imarker.stream.mosaic`: :class:`Mosaic`, the searched windows pasted into one image;
- :mod:`~imarker.stream.search`: :class:`TrackedSearch`, re-identify -> windows -> border strips
  -> confirm -> fall back, over the pipeline's :class:`Stages`.
"""

from __future__ import annotations

from .mosaic import GAP, Mosaic
from .search import MosaicSearch, Stages, TrackedSearch
from .tracker import RoiTracker, SearchPlan, TrackedQuad
from .windows import (
    Window,
    border_strips,
    choose_scale,
    inflow_edges,
    marker_window,
    merge_windows,
    pack_tiles,
    predict_corners,
    quad_inside,
)

__all__ = [
    "GAP",
    "Mosaic",
    "MosaicSearch",
    "Stages",
    "TrackedSearch",
    "RoiTracker",
    "SearchPlan",
    "TrackedQuad",
    "Window",
    "border_strips",
    "choose_scale",
    "inflow_edges",
    "marker_window",
    "merge_windows",
    "pack_tiles",
    "predict_corners",
    "quad_inside",
]
