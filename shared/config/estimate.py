"""The impact estimator and the trigger modes that commit a rail move."""

from __future__ import annotations

from typing import Literal, get_args

from pydantic import Field

from shared.config.base import Settings
from shared.config.behi import BehiSettings

# The estimate service's trigger modes (EstimateSettings.mode; services/estimate/policy.py).
TriggerMode = Literal["hardware", "network_ttc", "confidence", "deadline"]
TRIGGER_MODES: tuple[TriggerMode, ...] = get_args(TriggerMode)


def behis_per_shot(mode: TriggerMode, behi: BehiSettings) -> int:
    """How many BEHIs the sensor makes for one shot in this trigger mode.

    hardware commits at the behi.count-th prediction after the trigger, so a shot needs
    exactly that many; the other modes read a stream of behi.stream_count and commit when
    their own rule says so.
    """
    return behi.count if mode == "hardware" else behi.stream_count


class EstimateSettings(Settings):
    """The impact estimator and the policy that commits the one-shot rail command.

    The hardware mode waits for `behi.count` predictions (the BEHIs a trigger produces),
    so that number lives once, in `[behi]`.
    """

    # hardware: commit at the behi.count-th prediction after the trigger (the paper);
    # network_ttc: commit once the latest predicted TTC <= ttc_commit_s (the paper);
    # confidence: commit once x_std < commit_std_m, or at the rail's deadline (ours);
    # deadline: commit at the rail's deadline, the latest moment it can still get there (ours).
    mode: TriggerMode = "hardware"
    ttc_commit_s: float = Field(0.210, gt=0, le=5.0)
    commit_std_m: float = Field(0.015, gt=0, le=1.0)
    # Fewest predictions a network_ttc or confidence commit rests on (a line needs two).
    min_predictions: int = Field(3, ge=2, le=1000)
    # Slack before the deadline: inference latency, GPIO command latency, settling.
    margin_s: float = Field(0.020, ge=0, le=1.0)
    # False is the paper's ablation: every prediction weighs the same.
    weighted: bool = True
    # "drag" (ours): the paper's line on the clock on which the flight is uniform under the
    # ball's quadratic drag (services/estimate/wls.py DragWarp): the impact is read where the
    # ball has flown to the rail plane. "line": the paper's x = b0 + b1 t. "drag" has the
    # lower impact error in every mode and catches more over 7-20 m/s (docs/perception.md).
    # "curve" (ours): the drag clock's line plus the sideways curve that sidespin gives under
    # drag, with a prior on its curvature (services/estimate/curve.py).
    motion_model: Literal["line", "drag", "curve"] = "drag"
    # The "curve" model's prior: the std of each part of the sideways acceleration (m/s^2)
    # it assumes before the predictions show one; inf: none. 5: about what a 30 degree tilt
    # gives at the launcher's top spin and speed (2 + 5.5 m/s^2 at 40 rev/s, 13 m/s). Looser
    # follows the labels' own curve closer and the network's errors further
    # (docs/perception.md measures 1-50).
    curve_accel_std_mps2: float = Field(5.0, gt=0)
    # The impact time is the mean of t + ttc over every prediction since the trigger (0, the
    # paper) or over the latest K (ours): the network's TTC improves as the ball nears.
    impact_window: int = Field(0, ge=0, le=1000)
    # How each prediction counts in that mean: "sigma" (ours) by 1 / sigma_ttc^2, the
    # network's own TTC sigma, as the line weighs x by 1 / sigma^2; "equal" the paper's. A
    # model without a TTC sigma counts every one the same either way (docs/perception.md).
    ttc_weights: Literal["equal", "sigma"] = "sigma"
    # A shot with no commit this long after it opened is given up: a safe command
    # (actuate.safe_action) with the reason, and a warning in the log.
    timeout_s: float = Field(1.0, gt=0, le=60.0)
    # A shot whose predictions stop (none this long after the trigger or the last one) is
    # given up the same way: "estimate timed out" (infer or sensor gone, the link lost).
    # Shorter gets the reason to the judge before a fast ball lands, but a CPU stall that
    # long (seen once at 205 ms on a loaded 2-core machine) then loses a catch.
    prediction_timeout_s: float = Field(0.3, gt=0, le=10.0)
    # The heartbeat the actuator's watchdog waits for (actuate.watchdog_s): this often.
    heartbeat_period_s: float = Field(0.1, gt=0, le=10.0)
    # No mode commits an estimate whose impact is not after the commit ("estimate past"):
    # the move could only leave the rail off-centre for the next shot; nor one due sooner
    # than soonest_speed_factor allows ("estimate too soon"). Off only for benchmarks with
    # untrained models.
    drop_late_decisions: bool = True
    # A prediction whose ball-present probability is below this is no flight (nothing, a
    # still or noisy scene, a ball crossing the view): the policy leaves it out, and a shot
    # with fewer than min_predictions others is given up ("no ball seen"), never guessed.
    # Models without a presence head always read 1.
    min_presence: float = Field(0.5, ge=0, le=1.0)
    # No mode commits an estimate whose predictions scatter by more than this in the impact
    # x (the line's std and the spread of t + ttc, services/estimate/wls.py
    # x_scatter_std_m; not the TTC sigmas' floor of x_std, which every fast shot has): that
    # one-sigma spread is wider than the net catches around its centre
    # (0.10 m: half the default net's 0.24 m opening less the ball's 0.02 m radius), so the
    # move is a guess. The shot is given up with a hold ("estimate too uncertain"). What a
    # calibrated network does on what is no flight: a real recording of another camera, a
    # ball crossing the view (docs/results.md, "Refusal").
    max_x_std_m: float = Field(0.10, gt=0)
    # No mode commits an estimate whose impact comes sooner after the trigger than a ball
    # launched at this many times launcher.speed_max_mps reaches the rail under drag
    # ("estimate too soon"; 2: 0.159 s at the default 13 m/s, 0.103 s at 20). Faster than
    # that no launcher of the rig shoots; what reads so is an input that is not the launch's
    # ball (a real camera's still scene read as a ball near the rail just after a trigger,
    # docs/results.md, "Refusal"). Shots that a prediction opens (no trigger) are not held.
    soonest_speed_factor: float = Field(2.0, ge=1.0)
    # The sensor's track of the ball (`[track]`, shared/messages.py Track) is fused into the
    # drag estimate only while it saw the events up to this long before the latest
    # prediction: its gain comes from the last tens of ms in view (docs/results.md, "The
    # impact time from the ball's track"), and on this 2-core machine a track is 10-30 ms
    # old when the estimate reads it.
    track_max_age_s: float = Field(0.04, gt=0, le=1.0)
