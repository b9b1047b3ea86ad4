"""Polarizer-state tagging: parity, automatic phase from the frames, external trigger."""

from __future__ import annotations

import numpy as np
import pytest

from imarker.sources import open_source
from imarker.sources.base import Source
from imarker.sources.polarization import (
    AutoPhaseTagger,
    PatternTagger,
    PolarizedSource,
    TriggerTagger,
    change_sign,
)
from imarker.sources.trigger import EdgeListTrigger, SerialTrigger, open_trigger, parse_state
from imarker.types import Frame, ImarkerError, Polarization

ON, OFF, UND, UNK = Polarization.ON, Polarization.OFF, Polarization.UNDEFINED, Polarization.UNKNOWN


class _Frames(Source):
    def __init__(self, frames):
        super().__init__("frames")
        self.frames = frames

    @property
    def length(self):
        return len(self.frames)

    def _frames(self):
        yield from self.frames


def _sim_frames(n=12, **opts):
    extra = "".join(f",{k}={v}" for k, v in opts.items())
    with open_source(f"sim:setup=dynamic,frames={n},width=320,height=240{extra}") as src:
        frames = list(src)
    truth = [f.polarization for f in frames]
    stripped = [Frame(f.image, index=f.index, timestamp=f.timestamp, source=f.source) for f in frames]
    return stripped, truth


def test_parity_tagger_follows_the_paper_equation_and_phase():
    frames = [Frame(np.zeros((2, 2), np.uint8), index=i) for i in range(4)]
    assert [PatternTagger().tag(f) for f in frames] == [ON, OFF, ON, OFF]
    assert [PatternTagger(phase=1).tag(f) for f in frames] == [OFF, ON, OFF, ON]
    t = PatternTagger(pattern=("on", "undefined", "off", "off"))
    assert [t.tag(f) for f in frames] == [ON, UND, OFF, OFF]
    with pytest.raises(ImarkerError, match="polarizer state must be"):
        PatternTagger(pattern=("on", "maybe"))
    with pytest.raises(ImarkerError, match="phase must be >= 0"):
        PatternTagger(phase=-1)


def test_auto_phase_recovers_the_simulator_polarization():
    frames, truth = _sim_frames(12)
    tagger = AutoPhaseTagger()
    got = [tagger.tag(f) for f in frames]
    assert got[0] is UNK  # nothing to compare with yet
    assert got[1:] == truth[1:]
    assert tagger.phase == (0 if truth[0] is ON else 1)


def test_auto_phase_marks_a_half_relaxed_frame_undefined():
    frames, truth = _sim_frames(10)
    k = 6  # frame 6 caught the liquid crystal half-way from frame 5's state to its own
    mid = (frames[k - 1].image.astype(np.float32) + frames[k].image.astype(np.float32)) / 2
    frames[k] = Frame(np.round(mid).astype(np.uint8), index=k)
    tagger = AutoPhaseTagger()
    got = [tagger.tag(f) for f in frames]
    assert got[k] is UND
    assert got[1:k] == truth[1:k] and got[k + 1:] == truth[k + 1:]


def test_auto_phase_static_scene_is_undefined_and_bad_params_raise():
    img = np.full((64, 64), 100, np.uint8)
    tagger = AutoPhaseTagger()
    assert [tagger.tag(Frame(img, index=i)) for i in range(3)] == [UNK, UND, UND]
    with pytest.raises(ImarkerError, match="bright must be 'on' or 'off'"):
        AutoPhaseTagger(bright="yes")
    with pytest.raises(ImarkerError, match="undefined_ratio must be in"):
        AutoPhaseTagger(undefined_ratio=1.5)


def test_change_sign_ignores_motion_edges_and_sees_coherent_flips():
    rng = np.random.default_rng(0)
    a = rng.uniform(50, 150, (60, 80)).astype(np.float32)
    b = a.copy()
    b[10:20, 10:20] += 40  # CSR block brightens
    assert change_sign(a, b) == pytest.approx(40, abs=1)
    assert change_sign(b, a) == pytest.approx(-40, abs=1)
    with pytest.raises(ImarkerError, match="frames differ in size"):
        change_sign(a, b[:10])


def test_trigger_states_with_settle_and_exposure():
    trig = EdgeListTrigger([(1.0, "on"), (2.0, "off"), (3.0, "on")], settle_ms=50, exposure_ms=10)
    assert trig.state_at(0.5) is UNK
    assert trig.state_at(1.5) is ON
    assert trig.state_at(2.03) is UND  # relaxing after ON->OFF
    assert trig.state_at(2.5) is OFF
    assert trig.state_at(3.005) is UND  # exposure straddles the edge
    assert trig.state_at(3.02) is ON  # OFF->ON is fast: no settling
    with pytest.raises(ImarkerError, match="settle_ms must be >= 0"):
        EdgeListTrigger([], settle_ms=-1)


def test_trigger_tagger_and_csv_file(tmp_path):
    path = tmp_path / "edges.csv"
    path.write_text("time_s,state\n0.00,1\n0.05,0\n0.10,1\n", encoding="utf-8")
    trig = open_trigger(f"file:{path}")
    frames = [Frame(np.zeros((2, 2), np.uint8), index=i, timestamp=0.02 + 0.05 * i) for i in range(3)]
    src = PolarizedSource(_Frames(frames), TriggerTagger(trig), "trigger")
    assert [f.polarization for f in src] == [ON, OFF, ON]
    assert src.counts == {"on": 2, "off": 1}
    bad = tmp_path / "bad.csv"
    bad.write_text("x,1\n", encoding="utf-8")
    with pytest.raises(ImarkerError, match="time_s must be a number"):
        open_trigger(f"file:{bad}")
    with pytest.raises(ImarkerError, match="trigger must be NAME:TARGET"):
        open_trigger("gpio17")


class _FakeSerial:
    def __init__(self, port, baudrate, timeout):
        self.lines = [b"1\n", b"garbage\n", b"0\n"]
        self.closed = False

    def readline(self):
        import time

        time.sleep(0.01)
        return self.lines.pop(0) if self.lines else b""

    def close(self):
        self.closed = True


def test_serial_trigger_records_edges_from_lines():
    trig = SerialTrigger("/dev/ttyACM0", serial_factory=_FakeSerial).start()
    import time

    deadline = time.monotonic() + 2
    while len(trig._times) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    trig.close()
    assert trig._states == [ON, OFF] and trig.bad_lines == 1
    assert trig.state_at(time.monotonic()) is OFF
    assert parse_state("HIGH") is ON


def test_polarizer_uri_wraps_any_source_and_feeds_the_temporal_revealer():
    with open_source("polarizer:sim:setup=dynamic,frames=6,width=320,height=240+method=parity,phase=0") as src:
        states = [f.polarization for f in src]
    assert states == [ON, OFF] * 3
    with open_source("polarizer:sim:setup=dynamic,frames=6,width=320,height=240+method=auto") as src:
        frames = list(src)
    assert [f.polarization for f in frames][1:] == [OFF, ON, OFF, ON, OFF]
    assert frames[1].meta["polarizer"] == "auto"
    with pytest.raises(ImarkerError, match="do not apply to method=parity"):
        open_source("polarizer:sim:+method=parity,bright=on")
    with pytest.raises(ImarkerError, match="needs trigger=serial:PORT"):
        open_source("polarizer:sim:+method=trigger")
    with pytest.raises(ImarkerError, match="method must be parity, auto or trigger"):
        open_source("polarizer:sim:+method=magic")


def test_pipeline_skips_undefined_frames_flagged_by_the_tagger():
    from imarker.config import PipelineConfig
    from imarker.pipeline import Pipeline

    frames, _ = _sim_frames(8)
    frames[4] = Frame(((frames[3].image.astype(np.uint16) + frames[4].image) // 2).astype(np.uint8), index=4)
    src = PolarizedSource(_Frames(frames), AutoPhaseTagger(), "auto")
    pipe = Pipeline(PipelineConfig(mode="temporal"))
    results = list(pipe.run(src))
    assert "undefined polarization" in results[4].skipped
    assert any(r.detections for r in results[5:])
