"""From events and triggers to BEHIs at the network's size, every period, as time advances.

The same pipeline serves every event source (simulator, AEDAT4 replay, live camera) and the
offline sample-set builder: a trigger opens a shot, events are fed in arrival order, and
`advance(now_us)` closes every window whose end the source clock has passed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from services.sensor.behi import BehiAccumulator, BehiError, CellClock, pack_behi
from services.sensor.events import Events
from services.sensor.noise import BackgroundActivityFilter
from services.sensor.resize import resize_binary
from shared.config import BehiSettings
from shared.messages import Behi, Stamps


@dataclass(frozen=True)
class BehiFrame:
    """One closed window: the BEHI at the network size and its times (rig clock, us)."""

    shot_id: int
    index: int
    start_us: int
    end_us: int
    t_us: int  # last event in the image, end_us - 1 when empty
    elapsed_s: float  # how long the image has been accumulating
    n_events: int
    images: npt.NDArray[np.uint8]  # (C, S, S) uint8 0/1: the crop (and the full view)

    @property
    def image(self) -> npt.NDArray[np.uint8]:
        """(S, S) uint8 0/1: channel 0, the crop."""
        image: npt.NDArray[np.uint8] = self.images[0]
        return image

    def message(self, stamps: Stamps) -> Behi:
        """The wire message of this BEHI (bit-packed images)."""
        channels, height, width = self.images.shape
        return Behi(
            shot_id=self.shot_id,
            index=self.index,
            start_us=self.start_us,
            end_us=self.end_us,
            t_us=self.t_us,
            elapsed_s=self.elapsed_s,
            n_events=self.n_events,
            width_px=width,
            height_px=height,
            channels=channels,
            bits=pack_behi(self.images.reshape(channels * height, width)),
            stamps=stamps,
        )


class BehiPipeline:
    """BEHIs every `period_s` after a trigger, `max_count` of them per shot."""

    def __init__(
        self, settings: BehiSettings, *, width_px: int, height_px: int, max_count: int
    ) -> None:
        if settings.resize == "area":
            raise BehiError(
                "behi.resize 'area' gives grey levels; the live BEHI stream needs maxpool or nearest"
            )
        x0, y0, w, h = settings.crop_px
        if x0 + w > width_px or y0 + h > height_px:
            raise BehiError(
                f"behi.crop_px {settings.crop_px} reaches outside the {width_px}x{height_px} sensor"
            )
        self._rows, self._cols = slice(y0, y0 + h), slice(x0, x0 + w)
        self.settings = settings
        self.max_count = max_count
        self.period_us = round(settings.period_s * 1e6)
        self.accumulator = BehiAccumulator.from_settings(
            settings, width_px=width_px, height_px=height_px
        )
        self._recent_us = [round(age * 1e6) for age in settings.recent_s]
        # maxpool: every channel from the latest event time of each output cell (CellClock),
        # updated as events enter the image, so closing a window reads S x S times instead of
        # resizing the crop (and the sensor) pixel by pixel.
        self._crop_clock: CellClock | None = None
        self._full_clock: CellClock | None = None
        self.recent: BehiAccumulator | None = None
        if settings.resize == "maxpool":
            self._crop_clock = CellClock(settings.crop_px, settings.input_size_px)
            self.accumulator.attach(self._crop_clock)
            if settings.full_view:
                self._full_clock = CellClock((0, 0, width_px, height_px), settings.input_size_px)
                self.accumulator.attach(self._full_clock)
        elif self._recent_us:
            # behi.recent_s: the latest event of every pixel, for the channels of where the
            # ball is; one sliding accumulator over the oldest age serves every age.
            self.recent = BehiAccumulator(
                width_px, height_px, window="sliding", window_us=self._recent_us[-1]
            )
        # behi.noise_filter_us: events with no neighbour firing that shortly before them are
        # not drawn (services/sensor/noise.py); its memory starts afresh at each trigger, as
        # the events a shot's BEHIs are built from do. With behi.noise_filter_min_hz, only in
        # a shot whose sensor was that noisy before its trigger (`activity_hz`).
        self.noise: BackgroundActivityFilter | None = None
        if settings.noise_filter_us > 0:
            self.noise = BackgroundActivityFilter(
                width_px=width_px, height_px=height_px, dt_us=settings.noise_filter_us
            )
        self._gate_us = round(settings.noise_gate_s * 1e6)
        # The open shot's: the background activity before its trigger (None: not measured,
        # no gate), and whether its events pass through the filter.
        self.activity_hz: float | None = None
        self.filtering = False
        self.shot_id = -1
        self._trigger_us = 0
        self._next_index = 0

    @property
    def gated(self) -> bool:
        """Whether the filter waits for a shot's background activity (noise_filter_min_hz)."""
        return self.noise is not None and self.settings.noise_filter_min_hz > 0

    @property
    def open(self) -> bool:
        """Whether a shot is open and has windows left to close."""
        return self.shot_id >= 0 and self._next_index < self.max_count

    def trigger(self, shot_id: int, trigger_us: int, before: Events | None = None) -> None:
        """Open a shot: its windows start at trigger_us (a new trigger drops the open shot).
        before: the events up to the trigger (time sorted; those in the behi.noise_gate_s
        before it count), which decide behi.noise_filter_min_hz's gate; None: none kept."""
        self.shot_id = shot_id
        self._trigger_us = int(trigger_us)
        self._next_index = 0
        self.accumulator.reset(self._trigger_us)
        if self.recent is not None:
            self.recent.reset(self._trigger_us)
        self.activity_hz = None
        self.filtering = self.noise is not None
        if self.noise is None:
            return
        if self.gated and before is not None:
            # The measurement leaves the filter's memory empty, as the shot starts it.
            self.activity_hz = self.noise.activity_hz(
                before, until_us=self._trigger_us, span_us=self._gate_us
            )
        else:
            self.noise.reset()
        if self.gated:
            self.filtering = (self.activity_hz or 0.0) >= self.settings.noise_filter_min_hz

    def feed(self, events: Events) -> None:
        """Add events (shape (n,), EVENT_DTYPE, time sorted, after the previous batch)."""
        if self.shot_id >= 0 and events.size:
            if self.noise is not None and self.filtering:
                events = self.noise(events)
            self.accumulator.add(events)
            if self.recent is not None:
                self.recent.add(events)
            if (end_us := self.next_end_us()) is not None:
                # Into the image now, those of the open window: closing it then has only
                # the last batch's events left to add.
                self.accumulator.settle(end_us)

    def next_end_us(self) -> int | None:
        """When the next window closes, or None when no shot is open."""
        if not self.open:
            return None
        return self._trigger_us + (self._next_index + 1) * self.period_us

    def advance(self, now_us: int) -> list[BehiFrame]:
        """Close every window that ends at or before now_us (all events before it were fed)."""
        frames = []
        while (end_us := self.next_end_us()) is not None and end_us <= now_us:
            window_start_us = (
                self._trigger_us
                if self.settings.window == "since_trigger"
                else max(self._trigger_us, end_us - round(self.settings.sliding_window_s * 1e6))
            )
            channels = self._channels(end_us, window_start_us)
            last_us = self.accumulator.last_event_us
            frames.append(
                BehiFrame(
                    shot_id=self.shot_id,
                    index=self._next_index,
                    start_us=window_start_us,
                    end_us=end_us,
                    t_us=end_us - 1 if last_us is None else last_us,
                    elapsed_s=(end_us - window_start_us) / 1e6,
                    n_events=self.accumulator.n_events,
                    images=np.stack(channels),
                )
            )
            self._next_index += 1
        return frames

    def _channels(self, end_us: int, start_us: int) -> list[npt.NDArray[np.uint8]]:
        """The channels of the window [start_us, end_us), each (S, S) uint8 0/1."""
        if self._crop_clock is not None:
            self.accumulator.settle(end_us)
            channels = [self._crop_clock.image(start_us)]
            if self._full_clock is not None:
                channels.append(self._full_clock.image(start_us))
            # The recent windows start no earlier than the shot: the clocks hold none before.
            channels += [self._crop_clock.image(end_us - age_us) for age_us in self._recent_us]
            return channels
        image = self.accumulator.image(end_us, copy=False)  # cropped and resized at once
        size, mode = self.settings.input_size_px, self.settings.resize
        channels = [resize_binary(image[self._rows, self._cols], size, mode)]
        if self.settings.full_view:
            channels.append(resize_binary(image, size, mode))
        if self.recent is not None:
            for age_us in self._recent_us:
                recent = self.recent.image(
                    end_us, region=(self._rows, self._cols), window_us=age_us
                )
                channels.append(resize_binary(recent, size, mode))
        return channels
