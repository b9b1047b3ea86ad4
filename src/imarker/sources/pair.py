"""Two sources combined into synchronized pairs for dual vision."""

from __future__ import annotations

import time
from typing import Any, Iterator

import cv2

from ..types import Frame, ImarkerError
from .base import Source

__all__ = ["PairSource", "open_pair_uri"]


class PairSource(Source):
    """Pairs the i-th frame of ``first`` with the i-th frame of ``second`` (offline sources).

    Frames are checked for equal size unless ``resize_second`` is set, in which case the second
    view is resized to the first's size. Stops at the shorter source.
    """

    is_pair = True

    def __init__(self, first: Source, second: Source, resize_second: bool = False) -> None:
        super().__init__(f"{first.name} + {second.name}")
        self.first, self.second = first, second
        self.resize_second = resize_second
        self.intrinsics = first.intrinsics

    @property
    def length(self) -> int | None:
        a, b = self.first.length, self.second.length
        return None if a is None or b is None else min(a, b)

    def _frames(self) -> Iterator[Frame]:
        it2 = iter(self.second)
        for f1 in self.first:
            t0 = time.perf_counter()
            try:
                f2 = next(it2)
            except StopIteration:
                return
            img2 = f2.image
            if img2.shape[:2] != f1.image.shape[:2]:
                if not self.resize_second:
                    raise ImarkerError(
                        f"pair frame {f1.index}: views differ in size "
                        f"({f1.image.shape[1]}x{f1.image.shape[0]} vs {img2.shape[1]}x{img2.shape[0]}); "
                        "use a rig file or --resize-second"
                    )
                img2 = cv2.resize(img2, (f1.image.shape[1], f1.image.shape[0]), interpolation=cv2.INTER_AREA)
            acq = f1.acquisition_ms + f2.acquisition_ms + (time.perf_counter() - t0) * 1000.0
            yield Frame(
                f1.image, index=f1.index, timestamp=f1.timestamp, source=f1.source, acquisition_ms=acq,
                second=img2, polarization=f1.polarization, meta={**dict(f2.meta), **dict(f1.meta)},
            )

    def close(self) -> None:
        self.first.close()
        self.second.close()
        super().close()


def open_pair_uri(rest: str, options: dict[str, Any]) -> Source:
    """``pair:A,B`` where A and B are source strings (e.g. ``pair:uvc:0,uvc:1``)."""
    from .base import open_source

    parts = [p for p in rest.split(",") if p]
    if len(parts) != 2:
        raise ImarkerError(f"pair: needs exactly two sources separated by a comma, got {rest!r}")
    return PairSource(open_source(parts[0], **options), open_source(parts[1], **options))
