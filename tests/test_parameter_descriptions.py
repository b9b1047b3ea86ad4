"""Every parameter's description is one short sentence; the measurements behind it live in docs/tuning.md.

The descriptions reach users verbatim (``imarker config --defaults``, the GUI's tooltips, ``ros2
param describe``), so the schema itself is checked: every field of every model nested in
:class:`~imarker.config.PipelineConfig` (and the ROS node's own options) has a description of at
most ``MAX_CHARS`` characters that holds one sentence, and every description that points to
docs/tuning.md has an entry there under its dotted key.
"""

from __future__ import annotations

import re
import types
import typing
from pathlib import Path

import pytest
from pydantic import BaseModel

from imarker.config import PipelineConfig
from imarker.rosmsg.params import NodeOptions

MAX_CHARS = 200
TUNING = Path(__file__).resolve().parents[1] / "docs" / "tuning.md"

#: abbreviations whose full stop does not end a sentence
_ABBREVIATIONS = re.compile(r"\b(?:e\.g|i\.e|vs|cf|approx|etc|no|fig|eq)\.(?=\s)", re.IGNORECASE)
#: a sentence end: a full stop, question or exclamation mark followed by more text
_SENTENCE_END = re.compile(r"[.!?](?:\s+|$)(?=\S)")


def sentence_count(text: str) -> int:
    """Sentences in ``text``: full stops after abbreviations, inside numbers (0.5, 1e-3) or in
    file names (docs/tuning.md) do not end one; neither does a trailing full stop."""
    plain = _ABBREVIATIONS.sub("_", text.strip())
    return 1 + len(_SENTENCE_END.findall(plain))


def _models_in(annotation) -> list[type[BaseModel]]:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    if typing.get_origin(annotation) in (typing.Union, types.UnionType):
        return [m for a in typing.get_args(annotation) for m in _models_in(a)]
    return []


def _fields(model: type[BaseModel], prefix: str = ""):
    """(dotted key, FieldInfo) of every field of ``model`` and of the models nested in it."""
    for name, field in model.model_fields.items():
        key = f"{prefix}{name}"
        yield key, field
        for sub in _models_in(field.annotation):
            yield from _fields(sub, f"{key}.")


FIELDS = dict(_fields(PipelineConfig)) | dict(_fields(NodeOptions))


def test_the_walk_reaches_nested_and_optional_models():
    assert {"marker.size", "recognition.own.tile", "postprocess.roi.shape", "sync.slop_s", "stream.border_every"} <= set(FIELDS)
    assert len(FIELDS) > 150


def test_sentence_count_tells_one_sentence_from_two():
    assert sentence_count("edge search reaches this many cells inside the quad (0.5 px, e.g. 1e-3) (docs/tuning.md)") == 1
    assert sentence_count("odd px; 0 = off.") == 1
    assert sentence_count("despeckling, odd px; 0 = off. The direct read also takes the median") == 2
    assert sentence_count("reaches this far. 0.9 improved corners") == 2
    assert sentence_count("and this fraction ... and at least this") == 2


@pytest.mark.parametrize("key", sorted(FIELDS))
def test_every_parameter_description_is_one_sentence_of_at_most_200_characters(key):
    text = FIELDS[key].description
    assert text, f"{key} has no description: give it one sentence (unit, default, range, what it trades)"
    assert len(text) <= MAX_CHARS, f"{key}: {len(text)} characters; move the measurements to docs/tuning.md"
    assert sentence_count(text) == 1, f"{key} holds more than one sentence: {text!r}"


def _tuning_keys() -> list[str]:
    return re.findall(r"^### (\S+)$", TUNING.read_text(encoding="utf-8"), flags=re.MULTILINE)


def test_every_pointer_to_docs_tuning_has_an_entry_under_its_dotted_key():
    keys = _tuning_keys()
    pointing = sorted(k for k, f in FIELDS.items() if "docs/tuning.md" in (f.description or ""))
    assert len(pointing) >= 20
    assert not set(pointing) - set(keys), f"add these to docs/tuning.md: {sorted(set(pointing) - set(keys))}"


def test_every_entry_of_docs_tuning_names_a_parameter_once():
    keys = _tuning_keys()
    assert len(keys) == len(set(keys)), "a key has two entries in docs/tuning.md"
    assert not set(keys) - set(FIELDS), f"docs/tuning.md names keys the schema lacks: {sorted(set(keys) - set(FIELDS))}"
