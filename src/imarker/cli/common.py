"""Options shared by the commands that run the pipeline (detect, gui, batch, ros)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..config import PipelineConfig, load_config, with_overrides
from ..sources import Source, open_source
from ..types import ImarkerError, Mode

__all__ = [
    "add_pipeline_options",
    "config_from_args",
    "default_sim_uri",
    "open_sources",
    "parse_triplet",
    "parse_pair",
]

#: the built-in scene per mode when no SOURCE is given
_DEFAULT_SIM = {
    Mode.MASKING: "sim:setup=static,variant=visible,frames=30",
    Mode.THRESHOLDING: "sim:setup=static,variant=uv,frames=30",
    Mode.TEMPORAL: "sim:setup=dynamic,variant=visible,frames=30",
    Mode.SPATIAL: "sim:setup=dual,variant=visible,frames=30",
    Mode.PRINTED: "sim:setup=printed,frames=30",
}


def default_sim_uri(mode: Mode) -> str:
    return _DEFAULT_SIM[mode]


def parse_triplet(text: str, name: str) -> tuple[int, int, int]:
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 3:
        raise ImarkerError(f"{name} must be three comma-separated integers H,S,V (e.g. 35,50,40), got {text!r}")
    try:
        return tuple(int(p) for p in parts)  # type: ignore[return-value]
    except ValueError:
        raise ImarkerError(f"{name} must be integers H,S,V, got {text!r}") from None


def parse_pair(text: str, name: str) -> tuple[int, int]:
    parts = [p.strip() for p in str(text).split(",")]
    if len(parts) != 2:
        raise ImarkerError(f"{name} must be LOW,HIGH (e.g. 0,90), got {text!r}")
    try:
        return int(parts[0]), int(parts[1])
    except ValueError:
        raise ImarkerError(f"{name} must be integers LOW,HIGH, got {text!r}") from None


def add_pipeline_options(p: argparse.ArgumentParser) -> None:
    """The pipeline flags of the CLI contract; each overrides the --config file."""
    p.add_argument("--mode", choices=[m.value for m in Mode], help="reveal mode (default: masking)")
    p.add_argument("--config", metavar="FILE", help="YAML configuration (imarker config --defaults prints one)")
    p.add_argument("--dictionary", metavar="NAME[,NAME...]",
                   help="marker dictionary, e.g. 4x4_50, aruco_original, apriltag_36h11, a custom dictionary .yml "
                   "(OpenCV's format), or several, comma-separated, searched together")
    p.add_argument("--marker-size", type=float, metavar="METRES", help="marker side length in metres")
    p.add_argument("--camera", metavar="FILE", help="intrinsics: OpenCV YAML/XML or ROS camera_info YAML")
    p.add_argument("--color", metavar="NAME", help="masking: target colour preset (green, blue, red, ...)")
    p.add_argument("--hsv-lower", metavar="H,S,V", help="masking: lower HSV bound (H 0-179)")
    p.add_argument("--hsv-upper", metavar="H,S,V", help="masking: upper HSV bound (H 0-179)")
    p.add_argument("--channel", choices=["gray", "blue", "green", "red"], help="thresholding: channel")
    p.add_argument("--range", metavar="LOW,HIGH", help="thresholding: fixed grey-level range")
    p.add_argument("--rig", metavar="FILE", help="spatial: rig file from imarker calibrate rig")
    p.add_argument("--resize-second", action="store_true", help="spatial: resize the second view to the first")
    p.add_argument("--allow-mirrored", action="store_true", help="also decode mirror-image markers")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override any config key, e.g. --set postprocess.blur_kernel=5 (repeatable)")


def _yaml_value(text: str, item: str) -> Any:
    import yaml

    from ..fileio import load_yaml

    try:
        return load_yaml(text)
    except yaml.YAMLError:
        return text
    except ImarkerError as exc:
        raise ImarkerError(f"--set {item[:60]}: {exc}") from None


def config_from_args(args: argparse.Namespace, base: PipelineConfig | None = None) -> PipelineConfig:
    """The configuration: ``base`` (defaults), then --config, then --set, then the dedicated flags."""
    cfg = load_config(args.config) if getattr(args, "config", None) else (base or PipelineConfig())
    over: dict[str, Any] = {}
    for item in getattr(args, "set", []) or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ImarkerError(f"--set expects KEY=VALUE, got {item!r}")
        over[key.strip()] = _yaml_value(value, item)
    if getattr(args, "mode", None):
        over["mode"] = args.mode
    if getattr(args, "dictionary", None):
        over["marker.dictionary"] = args.dictionary
    if getattr(args, "marker_size", None) is not None:
        over["marker.size"] = args.marker_size
    if getattr(args, "camera", None):
        over["camera"] = args.camera
    if getattr(args, "color", None):
        over["reveal.masking.color"] = args.color
    if getattr(args, "hsv_lower", None) or getattr(args, "hsv_upper", None):
        if not (args.hsv_lower and args.hsv_upper):
            raise ImarkerError("--hsv-lower and --hsv-upper must be given together")
        over["reveal.masking.hsv_lower"] = parse_triplet(args.hsv_lower, "--hsv-lower")
        over["reveal.masking.hsv_upper"] = parse_triplet(args.hsv_upper, "--hsv-upper")
    if getattr(args, "channel", None):
        over["reveal.thresholding.channel"] = args.channel
    if getattr(args, "range", None):
        over["reveal.thresholding.range"] = parse_pair(args.range, "--range")
    if getattr(args, "rig", None):
        over["reveal.spatial.rig"] = args.rig
    if getattr(args, "resize_second", False):
        over["reveal.spatial.resize_second"] = True
    if getattr(args, "allow_mirrored", False):
        over["marker.allow_mirrored"] = True
    return with_overrides(cfg, over) if over else cfg


def size_given(args: argparse.Namespace) -> bool:
    """Whether the run names a marker size: --marker-size, --set marker.size(s)=..., or the
    --config file's marker.size / marker.sizes."""
    if getattr(args, "marker_size", None) is not None:
        return True
    if any(str(item).split("=")[0].strip() in ("marker.size", "marker.sizes") for item in getattr(args, "set", []) or []):
        return True
    if getattr(args, "config", None):
        from ..fileio import load_yaml

        data = load_yaml(Path(args.config).read_text(encoding="utf-8"))
        marker = data.get("marker") if isinstance(data, dict) else None
        return isinstance(marker, dict) and bool({"size", "sizes"} & set(marker))
    return False


def nothing_found_hint(args: argparse.Namespace, cfg: PipelineConfig, frames: int, markers: int) -> str:
    """A ``note: ...`` line for a run that found nothing with a default left unchanged (masking
    mode, the ARUCO_ORIGINAL dictionary) on real inputs; "" otherwise."""
    sources = getattr(args, "sources", None) or []
    if frames == 0 or markers > 0 or not sources or any(str(x).startswith("sim:") for x in sources):
        return ""  # the simulator renders the configured markers: no default to blame
    if cfg.mode is Mode.MASKING and not getattr(args, "mode", None):
        return ("note: no markers found in masking mode (the default: iMarkers revealed by their colour); for printed "
                "ArUco/AprilTag markers use --mode printed --dictionary NAME (4x4_50, aruco_original, apriltag_36h11, ...)")
    if cfg.marker.dictionary == PipelineConfig().marker.dictionary and not getattr(args, "dictionary", None):
        return (f"note: no {cfg.marker.dictionary} markers found (the default dictionary); name yours with --dictionary NAME "
                "(4x4_50, 5x5_100, apriltag_36h11, ...)")
    return ""


def open_sources(sources: list[str], mode: Mode, **options: Any) -> Source:
    """Open the positional SOURCE arguments for ``mode`` (two sources pair up for spatial)."""
    if not sources:
        sources = [default_sim_uri(mode)]
    if mode is Mode.SPATIAL:
        if len(sources) == 2:
            return open_source(sources, pair=True, **options)
        if len(sources) > 2:
            raise ImarkerError(f"spatial mode takes SOURCE and SOURCE2 (first and second view), got {len(sources)} sources")
        src = open_source(sources[0], **options)
        if not src.is_pair:
            src.close()
            raise ImarkerError(
                "spatial mode needs two views: pass SOURCE (first, transmitted) and SOURCE2 (second, reflected), "
                "or a pair source such as sim:setup=dual or pair:uvc:0,uvc:1"
            )
        return src
    src = open_source(sources if len(sources) > 1 else sources[0], **options)
    if mode is Mode.TEMPORAL and src.length is not None and src.length < 2:
        src.close()
        raise ImarkerError("temporal mode needs at least two frames: pass a video, a folder, or two or more images")
    return src
