"""``KEY=VALUE`` overrides of parameter dataclasses (``cnr experiment --human``)."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from cnr.experiment.episode import EpisodeParams
from cnr.experiment.overrides import apply_overrides
from robot_agent.human_params import HumanParams


@dataclass(frozen=True)
class _Typed:
    ratio: float = 0  # an int default on a float field
    flag: bool | None = None
    count: int | None = None
    name: str = "x"
    sizes: tuple[int, ...] = ()
    nested: HumanParams | None = None


def test_overrides_read_each_field_as_its_type():
    p = apply_overrides(HumanParams(), [
        "p_correct=1", "answer_delay_s=3", "camera_dwell_s=none",
        "watched_cameras=study camera; hallway camera"], "--human")
    assert p.p_correct == 1.0 and p.answer_delay_s == 3.0 and p.camera_dwell_s is None
    assert p.watched_cameras == ("study camera", "hallway camera")
    assert p.p_no_answer == HumanParams().p_no_answer  # untouched fields keep their defaults
    assert apply_overrides(EpisodeParams(), ["max_steps=7"]).max_steps == 7
    assert apply_overrides(EpisodeParams(), ["record_trace=false"]).record_trace is False


@pytest.mark.parametrize(("item", "match"), [
    ("p_correct", "expected KEY=VALUE"),
    ("=1", "expected KEY=VALUE"),
    ("p_corect=1", "unknown field 'p_corect'; fields: p_correct, "),
    ("p_correct=high", "p_correct='high': not a number"),
    ("p_correct=nan", "not a finite number"),
    ("p_correct=none", "p_correct cannot be unset"),
    ("p_correct=2", r"HumanParams.p_correct must be in \[0, 1\], got 2.0"),
    ("answer_delay_s=-1", "HumanParams.answer_delay_s must be positive or zero"),
])
def test_bad_overrides_name_what_is_wrong(item, match):
    with pytest.raises(ValueError, match=match) as err:
        apply_overrides(HumanParams(), [item], "--human")
    assert str(err.value).startswith("--human")


def test_bad_whole_number_and_flag():
    with pytest.raises(ValueError, match=r"max_steps='2\.5': not a whole number"):
        apply_overrides(EpisodeParams(), ["max_steps=2.5"])
    with pytest.raises(ValueError, match="record_trace='maybe': not true or false"):
        apply_overrides(EpisodeParams(), ["record_trace=maybe"])


def test_overrides_follow_the_annotation_not_the_default():
    t = apply_overrides(_Typed(), ["ratio=0.5", "flag=true", "count=3", "name= kitchen ",
                                   "sizes=3;4"])
    assert t == _Typed(0.5, True, 3, "kitchen", (3, 4))
    assert apply_overrides(t, ["flag=none", "count=none"]) == _Typed(0.5, None, None,
                                                                     "kitchen", (3, 4))
    with pytest.raises(ValueError, match="sizes='x': not a number"):
        apply_overrides(_Typed(), ["sizes=3;x"])
    with pytest.raises(ValueError, match=r"nested: a .* field cannot be set"):
        apply_overrides(_Typed(), ["nested=1"])
