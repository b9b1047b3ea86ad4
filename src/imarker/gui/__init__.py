"""The live web GUI: a local aiohttp app that shows the pipeline's views and edits its parameters.

It is a front end (an adapter): one worker thread owns the source and a
:class:`imarker.pipeline.Pipeline`; every parameter edit goes through
:func:`imarker.config.with_overrides` and :meth:`Pipeline.update`. The controls are generated
from the configuration model (:func:`control_specs`), so they never drift from it.

Pure helpers, usable without aiohttp:

- :func:`control_specs` -- the editable fields of :class:`~imarker.config.PipelineConfig`.
- :func:`hsv_range_from_pixels` -- the eyedropper: an OpenCV-scale HSV range from image pixels.
- :func:`safe_file_name` -- the one rule for names of files the GUI writes.

Run it with ``imarker gui [SOURCE] --mode ...`` (needs ``pip install 'imarker[gui]'``).
"""

from .controls import control_specs, mode_sections
from .eyedropper import hsv_range_from_pixels
from .files import safe_file_name

__all__ = ["control_specs", "mode_sections", "hsv_range_from_pixels", "safe_file_name"]
