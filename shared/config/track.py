"""The ball's flight tracked online in the events (the sensor's track stage) and how the
estimate uses it (services/sensor/flighttrack.py, docs/perception.md)."""

from __future__ import annotations

from pydantic import Field

from shared.config.base import Settings


class TrackSettings(Settings):
    """`[track]`: the physical flight fitted to the ball's blobs as the shot goes on.

    The sensor fits gravity, drag and spin from the launcher through the calibrated camera
    (`[camera]`, `launcher.position_m`) to the ball's image per 2 ms window (the fit of
    `dataset autolabel`, causal), in a process of its own, and publishes its impact time and
    x with their stds after each BEHI it reaches in time; the estimate fuses them with the
    network's by their stds (the drag motion model; `estimate.track_max_age_s`). Its impact
    time does not come from the ball's blob size, which is what a sensor unlike the training
    ones moves. Off by default: it takes most of a core during each flight, and on a
    2-core host the last event -> command p99 about doubles (docs/results.md, "The ball's
    track in the stack").
    """

    enabled: bool = False
    # No fit before this long after the trigger (too few windows to hold a track).
    first_s: float = Field(0.06, ge=0.0, le=1.0)
    # A BEHI whose fit would start this long after its end is not fitted (the stage is
    # behind: its fit would be too old to use, `estimate.track_max_age_s`).
    max_lag_s: float = Field(0.01, ge=0.0, le=1.0)
    # The stds the track publishes: its fit's (the covariance's, times autolabel.SIGMA_SCALE)
    # times this. The fit's stds hold at one std and are too sure beyond (on the drawn-sensor
    # validation set 95 % of its impact-time errors need 3.3 of them, on the demo's shots
    # 2.6), and the estimate's own impact-time std is wide (100 % within two), so the fusion
    # gave the track more weight than its tails earn; twice its stds is what the deadline
    # runs in docs/results.md ("The ball's track in the stack") measured.
    std_scale: float = Field(2.0, gt=0.0, le=100.0)
