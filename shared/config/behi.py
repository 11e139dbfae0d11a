"""Binary Event History Images: the network's input."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from shared.config.base import Settings


def _recent_ages(value: object) -> object:
    """behi.recent_s as written, one age (0 for none) or a list of them -> a tuple of ages.

    Checkpoints and sample sets made before the list form hold one number; this reads both.
    """
    if isinstance(value, int | float) and not isinstance(value, bool):
        return () if value == 0 else (value,)
    if isinstance(value, list):
        return tuple(value)
    return value


class BehiSettings(Settings):
    """Binary Event History Images: how often, over what window, at what network size."""

    period_s: float = Field(0.010, gt=0)
    window: Literal["since_trigger", "sliding"] = "since_trigger"
    sliding_window_s: float = Field(0.030, gt=0)
    # BEHIs per shot in hardware-trigger mode (12 x 10 ms = 120 ms).
    count: int = Field(12, ge=1)
    # BEHIs per shot when every BEHI is inferred (network_ttc, confidence): 60 x 10 ms, longer
    # than the slowest flight, so a late network-TTC commit still has its BEHIs.
    stream_count: int = Field(60, ge=1, le=1000)
    # Ours: 128 px over a 256 x 192 region around the launcher (the paper: 250 over the whole
    # sensor, crop_px = [0, 0, 640, 480]); see docs/perception.md for the measurements.
    input_size_px: int = Field(128, ge=16)
    resize: Literal["maxpool", "area", "nearest"] = "maxpool"
    # Region of interest (x0, y0, width, height) in sensor pixels, cut out before the resize:
    # where the ball flies during the first ~200 ms with the default camera.
    crop_px: tuple[int, int, int, int] = (192, 64, 256, 192)
    # Ours: a second channel, the same BEHI over the whole sensor at input_size_px, so the
    # network still sees the ball once it has flown out of crop_px (after ~200 ms; half the
    # shots by 250 ms). Measured at 500 training shots it lost more early precision than it
    # won late (docs/perception.md), so it is off.
    full_view: bool = False
    # Ours: one more channel over the crop per age in recent_s, the pixels whose latest event
    # lies in the last `age` seconds: where the ball is now, beside where it has been. A BEHI
    # since the trigger holds no time; these channels date the trail. The shipped model takes
    # one (0.02 s; measured in docs/perception.md); 0 or [] turns them off (a one-channel
    # model); a list of increasing ages, e.g. [0.01, 0.02, 0.04, 0.08, 0.16], gives one
    # channel each.
    recent_s: tuple[float, ...] = (0.02,)
    # Ours: the background-activity filter in front of the BEHI (services/sensor/noise.py): an
    # event is drawn only if one of its 8 neighbours fired at most this long (us) before it;
    # 0: off. A model trained with it is served only with it (infer refuses another value);
    # the shipped model is trained without it (the sensor ranges' noise is in its training),
    # and served with 2000 it reads x closer and the TTC later (docs/results.md, "The
    # background-activity filter").
    noise_filter_us: int = Field(0, ge=0, le=1_000_000)
    # Ours: with noise_filter_us set, the filter draws a shot's BEHIs only when the sensor's
    # background activity before its trigger reaches this rate: the events the filter drops
    # over the noise_gate_s before the trigger, per pixel per second (the nominal sensor
    # 0.11, a camera's own filtering 0.01 or less); 0: every shot is filtered. Where fewer
    # than noise_gate_s of events precede the trigger the rate reads low and the shot is not
    # filtered (simulated shots hold events.lead_s, 0.05 s; the sensor keeps 0.2 s, the most
    # noise_gate_s may be).
    noise_filter_min_hz: float = Field(0.0, ge=0)
    noise_gate_s: float = Field(0.05, gt=0, le=0.2)

    @field_validator("recent_s", mode="before")
    @classmethod
    def _one_age(cls, value: object) -> object:
        return _recent_ages(value)

    @field_validator("recent_s")
    @classmethod
    def _ages(cls, ages: tuple[float, ...]) -> tuple[float, ...]:
        if any(not 0 < age < 1e3 for age in ages) or list(ages) != sorted(set(ages)):
            raise ValueError(
                f"recent_s must be 0 or ages in seconds, each > 0 and increasing; got {list(ages)}"
            )
        return ages

    @property
    def channel_names(self) -> tuple[str, ...]:
        """The channels of a BEHI as the network takes it, in order (the first is the crop)."""
        recent = (
            ("recent",)
            if len(self.recent_s) == 1
            else tuple(f"recent_{age * 1e3:g}ms" for age in self.recent_s)
        )
        return ("crop",) + (("full_view",) if self.full_view else ()) + recent

    @property
    def channels(self) -> int:
        """How many channels a BEHI has: the crop, the full view and the recent crop if on."""
        return len(self.channel_names)

    @model_validator(mode="after")
    def _crop(self) -> BehiSettings:
        x0, y0, width, height = self.crop_px
        if x0 < 0 or y0 < 0 or width < 1 or height < 1:
            raise ValueError(
                f"crop_px {self.crop_px} must be (x0 >= 0, y0 >= 0, width >= 1, height >= 1)"
            )
        return self
