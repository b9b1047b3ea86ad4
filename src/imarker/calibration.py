"""Camera intrinsics and dual-vision rig calibration.

Camera: detect a chessboard or ChArUco board in many views, reject blurred and duplicate views,
and solve OpenCV's pinhole + distortion model; the result carries the reprojection error per view
and overall and is written with :func:`imarker.camera.save_intrinsics` (OpenCV and ROS formats).

Rig: the homography that registers the second (reflected) view onto the first. From a board
seen by both cameras (corner correspondences, least squares over all pairs) or from a textured
scene (:func:`imarker.reveal.spatial.estimate_homography`: ORB + MAGSAC + ECC with the mirror
hypothesis). The residual registration error is measured independently by phase correlation of
image patches after warping; the gain ratio by :func:`imarker.reveal.spatial.estimate_gain_ratio`.

Board strings::

    chessboard:COLSxROWS:SQUARE            inner corners, square side in metres, e.g. chessboard:9x6:0.024
    charuco:SQUARESXxSQUARESY:SQUARE:MARKER:DICT   e.g. charuco:5x7:0.04:0.02:DICT_6X6_250

Example
-------
>>> board = parse_board("chessboard:9x6:0.024")
>>> board.object_points().shape
(54, 3)
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Sequence

import cv2
import numpy as np

from .dictionaries import get_dictionary
from .reveal.spatial import align_second_view, estimate_gain_ratio, estimate_homography, registration_quality
from .rig import RigCalibration
from .types import CameraIntrinsics, ImarkerError, check_image

__all__ = [
    "Board",
    "parse_board",
    "BoardView",
    "detect_board",
    "sharpness",
    "ViewCollector",
    "CameraCalibration",
    "calibrate_camera",
    "RigResult",
    "calibrate_rig",
    "board_homography",
    "registration_residual_px",
]

_BOARD_HELP = "use chessboard:COLSxROWS:SQUARE (inner corners, metres) or charuco:SXxSY:SQUARE:MARKER:DICT"


# ---------------------------------------------------------------------------------------- boards
@dataclass(frozen=True)
class Board:
    """A calibration target. Chessboard: ``cols x rows`` inner corners; ChArUco: squares."""

    kind: str  #: "chessboard" or "charuco"
    cols: int
    rows: int
    square: float  #: square side, metres
    marker: float = 0.0  #: ChArUco marker side, metres
    dictionary: str = ""

    def __post_init__(self) -> None:
        if self.kind not in ("chessboard", "charuco"):
            raise ImarkerError(f"board kind must be chessboard or charuco, got {self.kind!r}; {_BOARD_HELP}")
        low = 2 if self.kind == "chessboard" else 3
        if self.cols < low or self.rows < low:
            raise ImarkerError(f"{self.kind} needs at least {low}x{low}, got {self.cols}x{self.rows}")
        if not self.square > 0:
            raise ImarkerError(f"board square size must be > 0 metres, got {self.square}")
        if self.kind == "charuco" and not 0 < self.marker < self.square:
            raise ImarkerError(f"charuco marker size must be in (0, square={self.square}), got {self.marker}")

    def charuco(self) -> cv2.aruco.CharucoBoard:
        return cv2.aruco.CharucoBoard((self.cols, self.rows), self.square, self.marker, get_dictionary(self.dictionary))

    def object_points(self) -> np.ndarray:
        """All corners in the board frame, ``(N, 3) float32`` metres (z = 0), in detection order."""
        if self.kind == "charuco":
            return np.asarray(self.charuco().getChessboardCorners(), np.float32).reshape(-1, 3)
        g = np.mgrid[0 : self.cols, 0 : self.rows].T.reshape(-1, 2)
        return np.hstack([g * self.square, np.zeros((len(g), 1))]).astype(np.float32)

    @property
    def corner_count(self) -> int:
        return self.cols * self.rows if self.kind == "chessboard" else (self.cols - 1) * (self.rows - 1)

    def image(self, px_per_square: int = 40, margin_squares: float = 0.5) -> np.ndarray:
        """The printable board, ``(H, W) uint8`` with a white margin (also the test texture)."""
        if px_per_square < 4:
            raise ImarkerError(f"px_per_square must be >= 4, got {px_per_square}")
        m = int(round(margin_squares * px_per_square))
        if self.kind == "charuco":
            w, h = self.cols * px_per_square, self.rows * px_per_square
            img = self.charuco().generateImage((w, h), marginSize=0)
        else:
            sq = np.where(np.indices((self.rows + 1, self.cols + 1)).sum(0) % 2 == 0, 0, 255).astype(np.uint8)
            img = np.kron(sq, np.ones((px_per_square, px_per_square), np.uint8))
        return cv2.copyMakeBorder(img, m, m, m, m, cv2.BORDER_CONSTANT, value=255)


def parse_board(text: str) -> Board:
    """Parse ``chessboard:9x6:0.024`` or ``charuco:5x7:0.04:0.02:DICT_6X6_250``."""
    parts = [p.strip() for p in str(text).split(":")]
    kind = parts[0].lower()
    n = {"chessboard": 3, "charuco": 5}.get(kind)
    try:
        if n is None or len(parts) != n:
            raise ValueError
        cols, rows = (int(v) for v in parts[1].lower().split("x"))
        sizes = [float(v) for v in parts[2:4]]
    except ValueError:
        raise ImarkerError(f"--board {text!r} is not understood; {_BOARD_HELP}") from None
    if kind == "chessboard":
        return Board("chessboard", cols, rows, sizes[0])
    get_dictionary(parts[4])
    return Board("charuco", cols, rows, sizes[0], sizes[1], parts[4])


# ------------------------------------------------------------------------------------ detection
@dataclass(frozen=True)
class BoardView:
    """One detected board: image corners and their board-frame points."""

    corners: np.ndarray  #: (N, 2) float32, px
    object_points: np.ndarray  #: (N, 3) float32, metres
    ids: np.ndarray  #: (N,) int32 corner ids (row-major for a chessboard)
    image_size: tuple[int, int]  #: (width, height)
    sharpness: float
    index: int = 0


def _gray(image: np.ndarray) -> np.ndarray:
    image = check_image(image, "image")
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


def sharpness(gray: np.ndarray, corners: np.ndarray | None = None) -> float:
    """Contrast-normalised variance of the Laplacian: ``1000 * var(Laplacian) / contrast^2``.

    Over the corners' bounding box when given; ``contrast`` is the 2nd-98th percentile range, so
    the value does not depend on exposure. A sharp board (40 px squares) scores 30-40; a Gaussian
    blur of sigma 1 px about 7, 1.5 px about 3, 3 px about 1 (larger squares score lower).
    """
    g = _gray(gray)
    if corners is not None and len(corners):
        x0, y0 = np.floor(corners.min(axis=0)).astype(int)
        x1, y1 = np.ceil(corners.max(axis=0)).astype(int)
        g = g[max(0, y0) : max(y0 + 2, y1 + 1), max(0, x0) : max(x0 + 2, x1 + 1)]
    lo, hi = np.percentile(g, (2, 98))
    contrast = max(8.0, float(hi - lo))
    return float(1000.0 * cv2.Laplacian(g, cv2.CV_64F).var() / (contrast * contrast))


def detect_board(image: np.ndarray, board: Board, index: int = 0) -> BoardView | None:
    """Find ``board`` in ``image``; None when it is not (fully, for a chessboard) visible."""
    gray = _gray(image)
    size = (gray.shape[1], gray.shape[0])
    if board.kind == "chessboard":
        ok, corners = cv2.findChessboardCornersSB(gray, (board.cols, board.rows), cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY)
        if not ok:
            return None
        c = corners.reshape(-1, 2).astype(np.float32)
        ids = np.arange(len(c), dtype=np.int32)
        obj = board.object_points()
    else:
        cb = board.charuco()
        cc, ci, _, _ = cv2.aruco.CharucoDetector(cb).detectBoard(gray)
        if ci is None or len(ci) < 6:
            return None
        c = cc.reshape(-1, 2).astype(np.float32)
        ids = ci.reshape(-1).astype(np.int32)
        obj = board.object_points()[ids]
    return BoardView(c, obj.astype(np.float32), ids, size, sharpness(gray, c), index)


# ------------------------------------------------------------------------------ view collection
@dataclass
class ViewCollector:
    """Accepts board views for calibration, rejecting blurred and duplicate ones.

    Parameters
    ----------
    board : Board
    min_sharpness : float
        :func:`sharpness` over the board below which a view is blurred.
    duplicate_px : float
        A view whose corners all lie within this mean distance (px) of an accepted view's is a
        duplicate (the board did not move).
    grid : (cols, rows)
        Cells of the coverage map.
    """

    board: Board
    min_sharpness: float = 3.0
    duplicate_px: float = 8.0
    grid: tuple[int, int] = (6, 4)
    views: list[BoardView] = field(default_factory=list)
    rejected: dict[str, int] = field(default_factory=lambda: {"no board": 0, "blurred": 0, "duplicate": 0, "size": 0})

    def add(self, image: np.ndarray, index: int = 0) -> tuple[bool, str]:
        """Try one image; returns (accepted, reason)."""
        view = detect_board(image, self.board, index)
        if view is None:
            self.rejected["no board"] += 1
            return False, "no board"
        return self.add_view(view)

    def add_view(self, view: BoardView) -> tuple[bool, str]:
        if self.views and view.image_size != self.views[0].image_size:
            self.rejected["size"] += 1
            return False, f"image size {view.image_size} differs from {self.views[0].image_size}"
        if view.sharpness < self.min_sharpness:
            self.rejected["blurred"] += 1
            return False, f"blurred (sharpness {view.sharpness:.0f} < {self.min_sharpness:.0f})"
        for other in self.views:
            common, a, b = np.intersect1d(view.ids, other.ids, return_indices=True)
            if len(common) >= 0.8 * max(len(view.ids), len(other.ids)):
                if float(np.mean(np.linalg.norm(view.corners[a] - other.corners[b], axis=1))) < self.duplicate_px:
                    self.rejected["duplicate"] += 1
                    return False, f"duplicate of view {other.index}"
        self.views.append(view)
        return True, "accepted"

    def coverage(self) -> np.ndarray:
        """``(rows, cols)`` counts of accepted corners per image cell."""
        cols, rows = self.grid
        out = np.zeros((rows, cols), int)
        if not self.views:
            return out
        w, h = self.views[0].image_size
        for v in self.views:
            cx = np.clip((v.corners[:, 0] / w * cols).astype(int), 0, cols - 1)
            cy = np.clip((v.corners[:, 1] / h * rows).astype(int), 0, rows - 1)
            np.add.at(out, (cy, cx), 1)
        return out

    @property
    def coverage_fraction(self) -> float:
        return float((self.coverage() > 0).mean())

    def coverage_text(self) -> str:
        """The coverage map as text: ``#`` covered cells, ``.`` empty ones (move the board there)."""
        rows = ["".join("#" if n else "." for n in row) for row in self.coverage()]
        return "\n".join(rows) + f"\n{len(self.views)} views, {100 * self.coverage_fraction:.0f}% of the image covered"


# ------------------------------------------------------------------------------ camera solving
@dataclass(frozen=True)
class CameraCalibration:
    intrinsics: CameraIntrinsics
    rms_px: float  #: overall reprojection error (RMS over all corners)
    per_view_px: tuple[float, ...]  #: RMS reprojection error per used view
    view_indices: tuple[int, ...]  #: source frame index of each used view

    def to_dict(self) -> dict:
        return {
            "intrinsics": self.intrinsics.to_dict(),
            "rms_px": self.rms_px,
            "per_view_px": list(self.per_view_px),
            "view_indices": list(self.view_indices),
        }


def calibrate_camera(views: Sequence[BoardView], min_views: int = 8, model: str = "plumb_bob",
                     fix_aspect: bool = False) -> CameraCalibration:
    """Solve intrinsics from board views (OpenCV ``calibrateCamera``).

    ``model``: ``plumb_bob`` (k1, k2, p1, p2, k3) or ``rational`` (8 coefficients).

    Raises
    ------
    ImarkerError
        With fewer than ``min_views`` usable views (the message says how many were usable and
        what to do), or views of different image sizes.
    """
    if model not in ("plumb_bob", "rational"):
        raise ImarkerError(f"model must be plumb_bob or rational, got {model!r}")
    if min_views < 3:
        raise ImarkerError(f"min_views must be >= 3, got {min_views}")
    views = list(views)
    if len(views) < min_views:
        raise ImarkerError(
            f"only {len(views)} usable board view(s), at least {min_views} needed; show the board at more "
            "positions, distances and tilts (sharp, not repeated), or lower --min-views"
        )
    sizes = {v.image_size for v in views}
    if len(sizes) != 1:
        raise ImarkerError(f"views have different image sizes {sorted(sizes)}; calibrate one resolution at a time")
    size = sizes.pop()
    flags = cv2.CALIB_RATIONAL_MODEL if model == "rational" else 0
    if fix_aspect:
        flags |= cv2.CALIB_FIX_ASPECT_RATIO
    obj = [v.object_points.reshape(-1, 1, 3) for v in views]
    img = [v.corners.reshape(-1, 1, 2) for v in views]
    try:
        rms, k, d, rvecs, tvecs = cv2.calibrateCamera(obj, img, size, None, None, flags=flags)
    except cv2.error as exc:
        raise ImarkerError(f"calibration failed ({exc.msg if hasattr(exc, 'msg') else exc}); add more varied views") from None
    per_view = []
    for o, i, r, t in zip(obj, img, rvecs, tvecs):
        proj, _ = cv2.projectPoints(o, r, t, k, d)
        per_view.append(float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - i.reshape(-1, 2)) ** 2, axis=1)))))
    d = np.asarray(d, np.float64).reshape(-1)
    d = d[:8] if model == "rational" else d[:5]
    intr = CameraIntrinsics(k, d, size[0], size[1])
    return CameraCalibration(intr, float(rms), tuple(per_view), tuple(v.index for v in views))


# --------------------------------------------------------------------------------------- rigs
@dataclass(frozen=True)
class RigResult:
    rig: RigCalibration
    method: str  #: "board" or "features"
    per_pair_residual_px: tuple[float, ...]
    pairs_used: int

    def to_dict(self) -> dict:
        return {**self.rig.to_dict(), "method": self.method, "per_pair_residual_px": list(self.per_pair_residual_px),
                "pairs_used": self.pairs_used}


def _is_mirrored(h: np.ndarray, at: tuple[float, float]) -> bool:
    """True when ``h`` reverses orientation near ``at`` (negative Jacobian determinant)."""
    x, y = at
    p = h @ np.array([x, y, 1.0])
    w = p[2]
    jac = (h[:2, :2] * w - np.outer(p[:2], h[2, :2])) / (w * w)
    return bool(np.linalg.det(jac) < 0)


def _grid_orders(board: Board) -> list[np.ndarray]:
    """Index permutations of a chessboard's corner grid that the detector may report."""
    g = np.arange(board.cols * board.rows).reshape(board.rows, board.cols)
    orders = [g, g[::-1, ::-1], g[:, ::-1], g[::-1, :]]
    if board.cols == board.rows:
        orders += [o.T for o in orders]
    return [o.reshape(-1) for o in orders]


def _fit(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, float]:
    h, _ = cv2.findHomography(src.astype(np.float64), dst.astype(np.float64), 0)
    if h is None:
        return np.eye(3), float("inf")
    proj = cv2.perspectiveTransform(src.reshape(-1, 1, 2).astype(np.float64), h).reshape(-1, 2)
    return h / h[2, 2], float(np.sqrt(np.mean(np.sum((proj - dst) ** 2, axis=1))))


def _board_correspondences(first: np.ndarray, second: np.ndarray, board: Board, mirrored: str) -> tuple[np.ndarray, np.ndarray] | None:
    """(second px, first px) corner correspondences of one pair, or None without a board in both."""
    v1 = detect_board(first, board)
    if v1 is None:
        return None
    w2 = second.shape[1]
    if board.kind == "charuco":
        # mirrored markers do not decode: detect on the flipped view and map the corners back
        cands = []
        if mirrored in ("auto", "no"):
            cands.append((detect_board(second, board), False))
        if mirrored in ("auto", "yes"):
            cands.append((detect_board(cv2.flip(second, 1), board), True))
        cands = [(v, f) for v, f in cands if v is not None]
        if not cands:
            return None
        v2, flipped = max(cands, key=lambda c: len(c[0].ids))
        c2 = v2.corners.copy()
        if flipped:
            c2[:, 0] = (w2 - 1) - c2[:, 0]
        common, a, b = np.intersect1d(v1.ids, v2.ids, return_indices=True)
        if len(common) < 6:
            return None
        return c2[b], v1.corners[a]
    v2 = detect_board(second, board)
    if v2 is None:
        return None
    best = None
    for order in _grid_orders(board):
        h, err = _fit(v2.corners[order], v1.corners)
        flip = _is_mirrored(h, (w2 / 2, second.shape[0] / 2))
        if (mirrored == "yes" and not flip) or (mirrored == "no" and flip):
            continue
        if best is None or err < best[0]:
            best = (err, order)
    if best is None:
        return None
    return v2.corners[best[1]], v1.corners


def board_homography(
    pairs: Sequence[tuple[np.ndarray, np.ndarray]], board: Board, mirrored: str = "auto"
) -> tuple[np.ndarray, list[float], int]:
    """Least-squares homography (second px -> first px) from board corners over all pairs.

    Returns (H, per-pair RMS corner residual px, pairs used). Raises ImarkerError when no pair
    shows the board in both views.
    """
    src, dst, spans = [], [], []
    for first, second in pairs:
        c = _board_correspondences(first, second, board, mirrored)
        if c is None:
            continue
        spans.append((sum(len(s) for s in src), len(c[0])))
        src.append(c[0])
        dst.append(c[1])
    if not src:
        raise ImarkerError("the board was not found in both views of any pair; show the whole board to both cameras")
    s, d = np.vstack(src), np.vstack(dst)
    h, _ = _fit(s, d)
    proj = cv2.perspectiveTransform(s.reshape(-1, 1, 2).astype(np.float64), h).reshape(-1, 2)
    err = np.sum((proj - d) ** 2, axis=1)
    per_pair = [float(np.sqrt(err[o : o + n].mean())) for o, n in spans]
    return h, per_pair, len(spans)


def registration_residual_px(first: np.ndarray, second: np.ndarray, homography: np.ndarray,
                             max_points: int = 400) -> float:
    """RMS misregistration (px) left after warping ``second`` onto ``first`` with ``homography``.

    Measured independently of how ``homography`` was found: corners of ``first`` are tracked into
    the warped, gain-matched second view by pyramidal Lucas-Kanade (forward-backward checked);
    the RMS of the best 80 % of the displacements (the rest may fall on CSR regions, which
    legitimately differ between the views). NaN when no corner can be tracked.
    """
    g1, g2 = _gray(first), _gray(second)
    h, w = g1.shape
    warped = align_second_view(g2, homography, (w, h))
    valid = align_second_view(np.full(g2.shape, 255, np.uint8), homography, (w, h))
    mask = cv2.erode((valid == 255).astype(np.uint8) * 255, np.ones((15, 15), np.uint8))
    gain = estimate_gain_ratio(g1, warped, valid)
    warped = cv2.convertScaleAbs(warped, alpha=gain)
    pts = cv2.goodFeaturesToTrack(g1, max_points, 0.01, 8, mask=mask)
    if pts is None or len(pts) < 4:
        return float("nan")
    lk = {"winSize": (21, 21), "maxLevel": 2, "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 40, 1e-3)}
    fwd, st1, _ = cv2.calcOpticalFlowPyrLK(g1, warped, pts, None, **lk)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(warped, g1, fwd, None, **lk)
    ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (np.linalg.norm((back - pts).reshape(-1, 2), axis=1) < 0.2)
    if ok.sum() < 4:
        return float("nan")
    d = np.sort(np.linalg.norm((fwd - pts).reshape(-1, 2)[ok], axis=1))
    d = d[: max(4, int(0.8 * len(d)))]
    return float(np.sqrt(np.mean(d * d)))


def calibrate_rig(pairs: Iterable[tuple[np.ndarray, np.ndarray]], board: Board | None = None,
                  mirrored: str = "auto") -> RigResult:
    """Register the second view onto the first from one or more image pairs.

    Parameters
    ----------
    pairs : (first, second) images, uint8 BGR or grey; all pairs share their sizes.
    board : a board seen by both cameras (corner correspondences), or None for feature matching
        on a textured scene (ORB + MAGSAC + ECC through :func:`estimate_homography`).
    mirrored : ``auto`` (detect), ``yes`` or ``no``.

    Raises
    ------
    ImarkerError
        Without pairs, with pairs of mixed sizes, or when no pair can be registered.
    """
    if mirrored not in ("auto", "yes", "no"):
        raise ImarkerError(f"mirrored must be auto, yes or no, got {mirrored!r}")
    grays = [(_gray(a), _gray(b)) for a, b in pairs]
    if not grays:
        raise ImarkerError("rig calibration needs at least one image pair (FIRST and SECOND)")
    sizes = {(a.shape[::-1], b.shape[::-1]) for a, b in grays}
    if len(sizes) != 1:
        raise ImarkerError(f"rig pairs differ in size: {sorted(sizes)}; calibrate one resolution at a time")
    (first_size, second_size), = sizes
    if board is not None:
        h, per_pair, used = board_homography(grays, board, mirrored)
        method = "board"
    else:
        cands = []
        for a, b in grays:
            try:
                cands.append(estimate_homography(a, b, mirrored).homography)
            except ImarkerError:
                continue
        if not cands:
            raise ImarkerError(
                "no pair could be registered from image features; point the rig at a textured, well-lit scene "
                "or use --board with a board seen by both cameras"
            )
        # the candidate that registers all pairs best (robust to one bad pair)
        h = max(cands, key=lambda c: np.mean([registration_quality(a, b, c) for a, b in grays]))
        per_pair = [registration_residual_px(a, b, h) for a, b in grays]
        used = len(cands)
        method = "features"
    gains = []
    for a, b in grays:
        aligned = align_second_view(b, h, first_size)
        valid = align_second_view(np.full(b.shape, 255, np.uint8), h, first_size)
        gains.append(estimate_gain_ratio(a, aligned, valid))
    finite = [r for r in per_pair if np.isfinite(r)]
    residual = float(np.sqrt(np.mean(np.square(finite)))) if finite else float("nan")
    rig = RigCalibration(
        homography=h, first_size=first_size, second_size=second_size,
        mirrored=_is_mirrored(h, (second_size[0] / 2, second_size[1] / 2)),
        gain_ratio=float(np.median(gains)), residual_px=residual,
    )
    return RigResult(rig, method, tuple(per_pair), used)

