"""Unit tests of imarker.config: validation, unknown keys, overrides, YAML round trips."""

from __future__ import annotations

import pytest
import yaml

from imarker.config import (
    COLOR_PRESETS,
    MarkerParams,
    MaskingParams,
    PipelineConfig,
    PostprocessParams,
    RecognitionParams,
    RetryParams,
    EscalationParams,
    ThresholdingParams,
    config_from_dict,
    config_to_dict,
    default_config_yaml,
    dump_config,
    flatten_config,
    load_config,
    with_overrides,
)
from imarker.types import ImarkerError, Mode


def test_default_config_is_masking_with_aruco_original():
    cfg = PipelineConfig()
    assert cfg.mode is Mode.MASKING
    assert cfg.marker.dictionary == "DICT_ARUCO_ORIGINAL"
    assert cfg.marker.size == 0.07


def test_config_models_are_frozen():
    cfg = PipelineConfig()
    with pytest.raises(Exception):
        cfg.mode = Mode.PRINTED  # type: ignore[misc]


def test_with_overrides_returns_a_new_config_and_leaves_the_old_one():
    cfg = PipelineConfig()
    new = with_overrides(cfg, {"mode": "thresholding", "postprocess.blur_kernel": 5, "marker.dictionary": "4x4_50"})
    assert new.mode is Mode.THRESHOLDING and new.postprocess.blur_kernel == 5
    assert new.marker.dictionary == "DICT_4X4_50"
    assert cfg.mode is Mode.MASKING and cfg.postprocess.blur_kernel == 0


def test_with_overrides_accepts_a_mapping_for_a_nested_model():
    new = with_overrides(PipelineConfig(), {"postprocess.roi": {"x": 1, "y": 2, "width": 30, "height": 40}})
    assert new.postprocess.roi is not None and new.postprocess.roi.width == 30


def test_with_overrides_unknown_leaf_key_lists_valid_keys():
    with pytest.raises(ImarkerError, match=r"unknown config key 'postprocess\.blurr'; valid keys here: .*blur_kernel"):
        with_overrides(PipelineConfig(), {"postprocess.blurr": 3})


def test_with_overrides_unknown_top_level_key_lists_valid_keys():
    with pytest.raises(ImarkerError, match=r"unknown config key 'bogus'.*mode, camera, marker, reveal, postprocess, recognition"):
        with_overrides(PipelineConfig(), {"bogus": 1})


def test_with_overrides_unknown_intermediate_key_lists_valid_keys():
    # "reveal.x.y": the unknown part is the section "x"; the message must still list the valid keys
    with pytest.raises(ImarkerError, match=r"unknown config key 'reveal\.x'.*masking.*thresholding.*temporal.*spatial"):
        with_overrides(PipelineConfig(), {"reveal.x.y": 1})


def test_config_from_dict_unknown_nested_key_lists_valid_keys():
    with pytest.raises(ImarkerError, match=r"unknown config key 'reveal\.masking\.colour'; valid keys here: color, hsv_lower, hsv_upper"):
        config_from_dict({"reveal": {"masking": {"colour": "red"}}})


def test_config_from_dict_rejects_a_non_mapping():
    with pytest.raises(ImarkerError, match="configuration must be a mapping"):
        config_from_dict([1, 2])  # type: ignore[arg-type]


@pytest.mark.parametrize("key", ["open_kernel", "close_kernel", "erode_kernel", "blur_kernel"])
@pytest.mark.parametrize("value", [4, -3, 2])
def test_postprocess_kernels_must_be_odd_and_positive(key, value):
    with pytest.raises(ImarkerError, match=rf"postprocess\.{key}: {key} must be 0 \(off\) or an odd integer >= 1, got {value}"):
        with_overrides(PipelineConfig(), {f"postprocess.{key}": value})


def test_postprocess_kernel_zero_means_off_and_odd_is_accepted():
    p = PostprocessParams(open_kernel=0, close_kernel=3, erode_kernel=1, blur_kernel=5)
    assert (p.open_kernel, p.close_kernel, p.erode_kernel, p.blur_kernel) == (0, 3, 1, 5)


def test_postprocess_adaptive_block_size_must_be_odd():
    with pytest.raises(ImarkerError, match="adaptive_block_size must be an odd integer >= 3, got 30"):
        config_from_dict({"postprocess": {"adaptive_block_size": 30}})


def test_thresholding_block_size_and_range_are_validated():
    with pytest.raises(ImarkerError, match="adaptive_block_size must be 0 \\(auto\\) or odd >= 3, got 4"):
        config_from_dict({"reveal": {"thresholding": {"adaptive_block_size": 4}}})
    with pytest.raises(ImarkerError, match="range must be LOW,HIGH with 0 <= LOW <= HIGH <= 255, got 200,100"):
        config_from_dict({"reveal": {"thresholding": {"range": [200, 100]}}})
    assert ThresholdingParams(range=(10, 20)).range == (10, 20)


@pytest.mark.parametrize(
    "lower, upper, match",
    [
        ((180, 0, 0), (10, 255, 255), "hsv_lower hue must be in 0-179"),
        ((0, 0, 0), (10, 256, 255), "hsv_upper saturation and value must be in 0-255"),
        ((-1, 0, 0), (10, 255, 255), "hsv_lower hue must be in 0-179"),
        ((0, 0, 300), (10, 255, 255), "hsv_lower saturation and value must be in 0-255"),
    ],
)
def test_hsv_bounds_outside_opencv_ranges_are_rejected(lower, upper, match):
    with pytest.raises(ImarkerError, match=match):
        with_overrides(PipelineConfig(), {"reveal.masking.hsv_lower": lower, "reveal.masking.hsv_upper": upper})


def test_hsv_bounds_must_come_together():
    with pytest.raises(ImarkerError, match="hsv_lower and hsv_upper must be given together"):
        config_from_dict({"reveal": {"masking": {"hsv_lower": [1, 2, 3]}}})


def test_masking_explicit_bounds_override_the_preset():
    p = MaskingParams(color="blue", hsv_lower=(20, 30, 40), hsv_upper=(50, 255, 255))
    assert p.bounds == ((20, 30, 40), (50, 255, 255))
    assert MaskingParams(color="Blue").bounds == COLOR_PRESETS["blue"]


def test_color_presets_cover_common_colours_and_red_wraps():
    for name in ("green", "blue", "red", "yellow"):
        assert name in COLOR_PRESETS
    lo, hi = COLOR_PRESETS["red"]
    assert lo[0] > hi[0]  # red wraps around hue 0


def test_unknown_color_lists_presets():
    with pytest.raises(ImarkerError, match="unknown color 'pink'; valid presets: green, blue, red"):
        with_overrides(PipelineConfig(), {"reveal.masking.color": "pink"})


def test_unknown_dictionary_in_config_lists_valid_names():
    with pytest.raises(ImarkerError, match=r"marker\.dictionary: unknown dictionary 'foo'.*4x4_50.*apriltag_36h11"):
        config_from_dict({"marker": {"dictionary": "foo"}})


def test_unknown_mode_in_config_lists_modes():
    with pytest.raises(ImarkerError, match="mode must be one of masking, thresholding"):
        config_from_dict({"mode": "uv"})


def test_marker_sizes_must_be_positive_and_size_of_falls_back():
    m = MarkerParams(size=0.05, sizes={3: 0.1})
    assert m.size_of(3) == 0.1 and m.size_of(4) == 0.05
    with pytest.raises(ImarkerError, match="marker size for id 3 must be > 0 metres"):
        config_from_dict({"marker": {"sizes": {3: -1.0}}})
    with pytest.raises(ImarkerError, match=r"marker\.size"):
        config_from_dict({"marker": {"size": 0}})


def test_temporal_and_spatial_bounds_are_validated():
    with pytest.raises(ImarkerError, match=r"reveal\.temporal\.undefined_ratio"):
        config_from_dict({"reveal": {"temporal": {"undefined_ratio": 1.5}}})
    with pytest.raises(ImarkerError, match=r"reveal\.spatial\.mirrored"):
        config_from_dict({"reveal": {"spatial": {"mirrored": "maybe"}}})


def test_rect_roi_needs_a_size():
    with pytest.raises(ImarkerError, match="a rect roi needs width >= 1 and height >= 1"):
        config_from_dict({"postprocess": {"roi": {"x": 3}}})


def test_dump_and_load_config_round_trip(tmp_path):
    cfg = with_overrides(
        PipelineConfig(),
        {"mode": "spatial", "marker.sizes": {4: 0.12}, "marker.ids": [1, 4],
         "reveal.masking.hsv_lower": [170, 50, 50], "reveal.masking.hsv_upper": [10, 255, 255]},
    )
    path = tmp_path / "cfg.yaml"
    path.write_text(dump_config(cfg))
    assert load_config(path) == cfg


def test_default_config_yaml_loads_to_the_defaults_and_has_descriptions(tmp_path):
    text = default_config_yaml()
    assert "# reveal mode: masking|thresholding|temporal|spatial|printed" in text
    path = tmp_path / "d.yaml"
    path.write_text(text)
    assert load_config(path) == PipelineConfig()


def test_load_config_empty_file_gives_defaults(tmp_path):
    path = tmp_path / "empty.yaml"
    path.write_text("")
    assert load_config(path) == PipelineConfig()


def test_load_config_missing_file(tmp_path):
    with pytest.raises(ImarkerError, match="config file not found: .*nope.yaml"):
        load_config(tmp_path / "nope.yaml")


def test_load_config_invalid_yaml(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("mode: [unclosed\n")
    with pytest.raises(ImarkerError, match="is not valid YAML"):
        load_config(path)


def test_load_config_unknown_key_names_the_file_and_valid_keys(tmp_path):
    path = tmp_path / "k.yaml"
    path.write_text(yaml.safe_dump({"postprocess": {"erode": 3}}))
    with pytest.raises(ImarkerError, match=r"k\.yaml: unknown config key 'postprocess\.erode'; valid keys here: .*erode_kernel"):
        load_config(path)


def test_flatten_config_gives_dotted_leaves_that_override_back():
    cfg = PipelineConfig()
    flat = flatten_config(cfg)
    assert flat["postprocess.blur_kernel"] == 0
    assert flat["marker.sizes"] == {}
    assert flat["mode"] == "masking"
    assert with_overrides(cfg, flat) == cfg


def test_config_to_dict_is_plain_yaml():
    d = config_to_dict(PipelineConfig())
    assert d["mode"] == "masking"
    assert yaml.safe_load(yaml.safe_dump(d)) == d


def test_model_fields_carry_descriptions():
    schema = PipelineConfig.model_json_schema()
    assert "properties" in schema
    for name, field in PostprocessParams.model_fields.items():
        assert field.description, name


# ---- renamed keys and values ------------------------------------------------------------------
def test_old_escalation_keys_are_refused_naming_the_new_ones(tmp_path):
    cfg = PipelineConfig()
    with pytest.raises(ImarkerError, match="^recognition.upscale is now recognition.escalate$"):
        with_overrides(cfg, {"recognition.upscale": "off"})
    with pytest.raises(ImarkerError, match="^recognition.retry.max_crops is now recognition.escalation.max_crops$"):
        with_overrides(cfg, {"recognition.retry.max_crops": 2})
    with pytest.raises(ImarkerError, match="^recognition.retry is now recognition.escalation$"):
        with_overrides(cfg, {"recognition": {"retry": {"max_crops": 2}}})
    path = tmp_path / "old.yaml"
    path.write_text("recognition:\n  upscale: 'off'\n")
    with pytest.raises(ImarkerError, match="recognition.upscale is now recognition.escalate$"):
        load_config(path)
    with pytest.raises(ValueError, match="recognition.retry is now recognition.escalation"):
        RecognitionParams(retry={"max_crops": 2})


def test_corner_refinement_subpix_is_refused_naming_edges():
    with pytest.raises(ImarkerError, match="^recognition.corner_refinement 'subpix' is now 'edges'"):
        with_overrides(PipelineConfig(), {"recognition.corner_refinement": "subpix"})
    with pytest.raises(ImarkerError, match="'subpix' is now 'edges'"):
        config_from_dict({"recognition": {"corner_refinement": "subpix"}})
    assert PipelineConfig().recognition.corner_refinement == "edges"
    # subpix names cv2.cornerSubPix wherever it is a value
    assert with_overrides(PipelineConfig(), {"stream.track_refine": "subpix"}).stream.track_refine == "subpix"


def test_new_escalation_keys_are_the_old_defaults_and_the_old_class_name_still_imports():
    r = PipelineConfig().recognition
    assert r.escalate == "auto" and RetryParams is EscalationParams and r.escalation == EscalationParams()
    cfg = with_overrides(PipelineConfig(), {"recognition.escalate": "off", "recognition.escalation.max_crops": 2})
    assert cfg.recognition.escalate == "off" and cfg.recognition.escalation.max_crops == 2



def test_an_unquoted_yaml_off_reaches_an_on_off_field_as_the_word(tmp_path):
    # YAML reads off / on / no / yes as booleans: `--set recognition.escalate=off` and
    # `escalate: off` in a file mean the value "off", wherever a field's values include it
    from imarker.config import load_config

    cfg = with_overrides(PipelineConfig(), {"recognition.escalate": False, "reveal.temporal.align": False, "stream.tracking": True})
    assert (cfg.recognition.escalate, cfg.reveal.temporal.align, cfg.stream.tracking) == ("off", "off", "on")
    path = tmp_path / "c.yaml"
    path.write_text("recognition:\n  escalate: off\nstream:\n  tracking: off\n")
    loaded = load_config(path)
    assert (loaded.recognition.escalate, loaded.stream.tracking) == ("off", "off")
    with pytest.raises(ImarkerError, match="recognition.escalate"):
        with_overrides(PipelineConfig(), {"recognition.escalate": True})  # "on" is not one of its values
