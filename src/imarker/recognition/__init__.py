"""Marker recognition on the revealed binary (or grey) image, split by stage as OpenCV's detector is.

- :mod:`~imarker.recognition.candidates`: where markers may be. OpenCV's contour search and read
  (``ArucoDetector``) and, for revealed binary masks, their borders traced directly
  (:class:`MaskContours`), behind one seam, :class:`CandidateSource`, so other quad detectors plug
  in beside them.
- :mod:`~imarker.recognition.decode`: the cells read, errors corrected, the code identified and
  scored (``hamming``, ``margin``); the re-read of tracked markers.
- :mod:`~imarker.recognition.corners`: corners from lines fitted to the four outer edges (all
  markers of a frame in one compiled pass), and the marker's polarity. The fit's rules are one
  value, :class:`EdgeFit` (:func:`edge_fit` of the configuration).
- :mod:`~imarker.recognition.escalation`: a bounded second look at quads that did not decode.
- :mod:`~imarker.recognition.detector`: :class:`MarkerDetector`, which orchestrates them.

What this adds around OpenCV's detector, and why:

- Polarity is automatic: CSR cells may form the black or the white cells of the code, so
  white-on-black markers are decoded too (``detectInvertedMarker``, and the escalation pass reads
  both polarities), and each detection says which it was.
- Mirror-image markers (seen from behind glass) are decoded on request by detecting on the
  flipped image; the corners are mapped back and keep the marker's own order.
- Quads that OpenCV found but could not decode (small, blurred, speckled, foreshortened, faint)
  get a bounded escalation pass (:class:`~imarker.config.EscalationParams`): their cells are read
  directly at edge-refined corners, then from a despeckled crop, then small or steep ones are
  searched again in an upscaled crop (plain, negative, CLAHE).
- Corners are refined on the grey image by fitting lines to the four outer edges (with the
  marker's polarity measured along them), all markers in one vectorised pass: OpenCV's contour
  sits up to half a cell inside fronto-parallel or blurred markers, which a local corner search
  cannot undo.
- Degenerate decodes are dropped: codes without 2-D structure (ARUCO_ORIGINAL 0/341/682/1023,
  what blobs decode as), non-convex or tiny quads. The same marker found twice (two polarities,
  two scales) is reported once.
"""

from __future__ import annotations

from ..kernels import EdgeFit
from .candidates import Candidates, CandidateSource, MaskContours, OpenCVCandidates
from .corners import edge_fit, refine_corners_batch, refine_corners_by_edges
from .decode import MAX_SHIFT_CELLS, CodeRead, Reidentified, code_errors, decode_confidence, read_codes, reidentify_quads
from .detector import MarkerDetector, deduplicate, detect_markers

__all__ = [
    "MarkerDetector", "detect_markers", "deduplicate", "refine_corners_by_edges", "refine_corners_batch", "decode_confidence", "edge_fit",
    "EdgeFit", "CodeRead", "read_codes", "code_errors", "Reidentified", "reidentify_quads", "MAX_SHIFT_CELLS", "Candidates",
    "CandidateSource", "MaskContours", "OpenCVCandidates",
]
