"""Every setting of a rig, in one place.

A rig is described by one TOML file whose tables mirror the models below
(`[launcher]`, `[camera]`, ...). Unknown keys, wrong types and out-of-range values
are rejected with an error that names the offending setting.

World frame (used by every service, see docs/geometry.md):
origin at the rail centre; x along the rail; y horizontal, from the rail plane towards
the launcher; z up. The rail plane is y = 0 and the net's bottom edge is at z = 0.
"""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from shared.errors import EvcatcherError


class ConfigError(EvcatcherError):
    """A setting is unknown, mistyped or out of range; the message names it."""


class Settings(BaseModel):
    """Base for every settings table: strict, immutable, no unknown keys."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True)


Vec3 = tuple[float, float, float]


class BallSettings(Settings):
    """A table-tennis ball and the air it flies through."""

    radius_m: float = Field(0.020, gt=0)
    mass_kg: float = Field(0.0027, gt=0)
    drag_coefficient: float = Field(0.40, ge=0)
    # Upper bound of the Magnus lift coefficient (table-tennis robotics papers use ~0.6).
    lift_coefficient: float = Field(0.60, ge=0)
    air_density_kgpm3: float = Field(1.2, ge=0)
    gravity_mps2: float = Field(9.81, ge=0)


class LauncherSettings(Settings):
    """Where the launcher stands and what shots it fires."""

    position_m: Vec3 = (0.0, 3.4, 0.25)
    speed_min_mps: float = Field(7.0, gt=0)
    speed_max_mps: float = Field(13.0, gt=0, le=20.0)
    # Aim: impact points are drawn uniformly in this box on the rail plane (y = 0).
    impact_x_half_range_m: float = Field(0.40, ge=0)
    impact_z_min_m: float = 0.06
    impact_z_max_m: float = 0.34
    # Spin about the horizontal axis perpendicular to the flight; positive = backspin (lift up).
    spin_min_rps: float = 0.0
    spin_max_rps: float = 40.0
    # Photoresistor trigger: delay after the ball leaves, and its jitter (std).
    trigger_latency_s: float = Field(0.0010, ge=0)
    trigger_jitter_s: float = Field(0.0002, ge=0)

    @model_validator(mode="after")
    def _ranges(self) -> LauncherSettings:
        if self.speed_min_mps > self.speed_max_mps:
            raise ValueError(
                f"speed_min_mps ({self.speed_min_mps}) is above speed_max_mps ({self.speed_max_mps})"
            )
        if self.impact_z_min_m > self.impact_z_max_m:
            raise ValueError("impact_z_min_m is above impact_z_max_m")
        if self.spin_min_rps > self.spin_max_rps:
            raise ValueError("spin_min_rps is above spin_max_rps")
        if self.position_m[1] <= 0:
            raise ValueError("position_m: the launcher must stand in front of the rail (y > 0)")
        return self


class FlightSettings(Settings):
    """Numerical integration of the ball's flight."""

    rate_hz: float = Field(2000.0, ge=1000.0)
    max_duration_s: float = Field(3.0, gt=0)


class CameraSettings(Settings):
    """A DVXplorer-like pinhole camera in front of the rail, looking at the launcher."""

    width_px: int = Field(640, gt=0)
    height_px: int = Field(480, gt=0)
    focal_px: float = Field(500.0, gt=0)
    principal_px: tuple[float, float] = (319.5, 239.5)
    # Brown-Conrady radial distortion (k1, k2); zero is an ideal pinhole.
    distortion_k: tuple[float, float] = (0.0, 0.0)
    position_m: Vec3 = (0.0, 0.25, -0.12)
    # Orientation as yaw (about z), pitch (about the camera's x, positive looks up),
    # roll (about the optical axis), in degrees; (0, 0, 0) looks along +y.
    yaw_pitch_roll_deg: Vec3 = (0.0, 5.0, 0.0)
    # Per-rig perturbation of the mounting pose, drawn from the rig seed (std).
    mount_position_std_m: float = Field(0.005, ge=0)
    mount_rotation_std_deg: float = Field(0.5, ge=0)


class EventSettings(Settings):
    """The per-pixel log-intensity contrast-threshold event model and its noise."""

    threshold_on: float = Field(0.25, gt=0)
    threshold_off: float = Field(0.25, gt=0)
    threshold_mismatch_std: float = Field(0.03, ge=0)
    refractory_us: int = Field(100, ge=0)
    # Rendering step: the ball moves at most this many pixels per step, within these bounds.
    max_shift_px_per_step: float = Field(0.5, gt=0)
    min_step_us: int = Field(20, gt=0)
    max_step_us: int = Field(500, gt=0, le=1000)
    background_activity_hz: float = Field(0.1, ge=0)
    hot_pixel_fraction: float = Field(1e-4, ge=0, le=0.01)
    hot_pixel_rate_hz: float = Field(100.0, ge=0)
    scene: Literal["ball", "background_motion"] = "ball"
    # Background motion: people walking across the view behind the flight.
    people: int = Field(2, ge=0, le=10)
    # Recording span around the flight.
    lead_s: float = Field(0.05, ge=0)
    tail_s: float = Field(0.02, ge=0)


class FrameSettings(Settings):
    """The global-shutter grayscale camera of the frame baseline (co-located with the DVS)."""

    enabled: bool = False
    fps: float = Field(76.0, gt=0)
    exposure_s: float = Field(0.004, gt=0)


class MocapSettings(Settings):
    """Motion capture of the ball: rate, noise and drop-outs."""

    rate_hz: float = Field(200.0, gt=0)
    noise_std_m: float = Field(0.001, ge=0)
    dropout_start_probability: float = Field(0.02, ge=0, le=1)
    dropout_max_samples: int = Field(8, ge=1)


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


class RailSettings(Settings):
    """The linear axis, its constant-jerk planner and the net on its carriage."""

    half_span_m: float = Field(0.30, gt=0)
    max_velocity_mps: float = Field(10.0, gt=0)
    max_acceleration_mps2: float = Field(50.0, gt=0)
    max_jerk_mps3: float = Field(1300.0, gt=0)
    # Precomputed position records at this spacing over the span.
    target_spacing_m: float = Field(0.02, gt=0)
    # Commanding (GPIO index) latency before the carriage starts to move.
    command_latency_s: float = Field(0.0005, ge=0)
    # After a shot the carriage returns to the centre.
    return_delay_s: float = Field(0.3, ge=0)
    net_width_m: float = Field(0.24, gt=0)
    net_height_m: float = Field(0.40, gt=0)
    net_bottom_z_m: float = 0.0

    @model_validator(mode="after")
    def _spacing(self) -> RailSettings:
        if self.target_spacing_m > self.half_span_m:
            raise ValueError("target_spacing_m is larger than half_span_m")
        return self


_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic)/(\[[0-9A-Fa-f:]+\]|[A-Za-z0-9.-]+):(\d{1,5})$")
ServiceName = Literal["sensor", "infer", "estimate", "actuate", "viz"]
SERVICE_NAMES: tuple[ServiceName, ...] = ("sensor", "infer", "estimate", "actuate", "viz")


def _check_endpoint(endpoint: str) -> str:
    match = _ENDPOINT.match(endpoint)
    if match is None or not 0 < int(match.group(3)) < 65536:
        raise ValueError(
            f"endpoint {endpoint!r} is not PROTOCOL/HOST:PORT with protocol tcp, udp, tls or quic"
        )
    return endpoint


class TlsSettings(Settings):
    """TLS on every link of a host, both ends proving who they are with certificates of one CA.

    The files are checked when a session is opened (a host never needs another host's keys);
    deploy/certs/make-certs.sh makes them, docs/security.md says how.
    """

    # The deployment's certificate authority: every peer's certificate must be signed by it.
    ca_certificate_file: str = Field(min_length=1)
    # Holds router-<host>.pem/.key for the host's router and <identity>.pem/.key for each
    # service (the certificate's common name is the identity access control matches).
    certificates_dir: str = Field(min_length=1)


class AuthSettings(Settings):
    """zenoh user/password authentication; the passwords live in a file, never in the rig TOML."""

    # zenoh's dictionary file, one `user:password` line per identity: each service logs in as
    # its own name, the router as router-<host>; the router admits every user listed.
    credentials_file: str = Field(min_length=1)


class NetworkSettings(Settings):
    """How one host's zenoh router listens, whom it connects to, and who may talk through it."""

    # The router of this host listens here; the host's services connect to it.
    listen: tuple[str, ...] = ("tcp/127.0.0.1:7447",)
    # Routers of other hosts to connect to (the Jetson + laptop split).
    connect: tuple[str, ...] = ()
    # Multicast scouting finds peers on a LAN; off by default so nothing leaves loopback.
    multicast_scouting: bool = False
    # A zenoh JSON5 file the router's and services' configurations start from (tuning).
    zenoh_config_file: str | None = None
    # How long a service (a client of the host's router) waits for the router to answer.
    connect_timeout_s: float = Field(10.0, ge=0, le=3600)
    # Security (docs/security.md); all off by default, where everything stays on loopback.
    tls: TlsSettings | None = None
    auth: AuthSettings | None = None
    # The router forwards only what shared/session.py's access policy allows: only estimate
    # publishes rail commands, only actuate receives them. Needs auth (the identities).
    access_control: bool = False

    @field_validator("listen", "connect")
    @classmethod
    def _endpoints(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        return tuple(_check_endpoint(item) for item in value)

    @model_validator(mode="after")
    def _security(self) -> NetworkSettings:
        for endpoint in (*self.listen, *self.connect):
            is_tls = endpoint.startswith("tls/")
            if self.tls is not None and not is_tls:
                raise ValueError(
                    f"endpoint {endpoint!r} is not tls/ although [tls] is set: "
                    "every link of a TLS host must be encrypted"
                )
            if self.tls is None and is_tls:
                raise ValueError(f"endpoint {endpoint!r} needs a [tls] table (certificates)")
        if self.access_control and self.auth is None:
            raise ValueError(
                "access_control needs [auth]: the rules tell services apart by their login"
            )
        if self.access_control and self.connect and self.tls is None:
            raise ValueError(
                "access_control with connect needs [tls]: a router this host connects to "
                "is known by its certificate only"
            )
        return self


class HostSettings(Settings):
    """One machine of a deployment: the services it runs and its network."""

    services: tuple[ServiceName, ...] = SERVICE_NAMES
    network: NetworkSettings = NetworkSettings()


class ModelSettings(Settings):
    """The prediction network: its variant, what it is fed, and how its outputs are scaled."""

    # "paper": 1 -> 64 -> 128 -> 128 -> 128 (370,947 parameters); "light": 1 -> 16 -> 32 -> 64 -> 64.
    variant: Literal["paper", "light"] = "light"
    # Feed the time since the BEHI began into the head (a since-trigger BEHI hides speed).
    elapsed_input: bool = False
    # Ours: two extra input channels holding each pixel's normalised (x, y) (CoordConv), so
    # the convolutions know where in the image a trail lies.
    coord_channels: bool = False
    # "pool": global average pool before the linear head (the paper); "flatten": the last
    # feature map flattened into the head, which keeps where the trail is.
    head: Literal["pool", "flatten"] = "pool"
    # Ours (needs elapsed_input): the head predicts the impact time since the input began, a
    # constant over a shot's since-trigger BEHIs, and ttc = that - elapsed.
    ttc_from_impact: bool = False

    @model_validator(mode="after")
    def _impact_needs_elapsed(self) -> ModelSettings:
        if self.ttc_from_impact and not self.elapsed_input:
            raise ValueError("ttc_from_impact needs elapsed_input")
        return self

    # The network predicts x / x_scale_m and ttc / ttc_scale_s (order-one numbers).
    x_scale_m: float = Field(0.4, gt=0, le=10.0)
    ttc_scale_s: float = Field(0.4, gt=0, le=10.0)
    # sigma = softplus(.) * x_scale_m + sigma_floor_m keeps 1 / sigma^2 finite in the estimator.
    sigma_floor_m: float = Field(0.001, gt=0, le=0.1)


class TrainSettings(Settings):
    """Training of the prediction network (the paper: 100 epochs, 2e-4, batch 16)."""

    epochs: int = Field(100, ge=1, le=100_000)
    learning_rate: float = Field(2e-4, gt=0, le=1.0)
    batch_size: int = Field(16, ge=1, le=4096)
    seed: int = Field(0, ge=0)
    threads: int = Field(2, ge=1, le=256)
    # Weight of the Gaussian NLL term (the paper's lambda).
    nll_weight: float = Field(0.1, ge=0, le=100.0)
    # constant: the paper's fixed learning rate; cosine: it falls from learning_rate to 0 over
    # the `epochs`, step by step (steadier last epochs, so no need to pick one by validation).
    lr_schedule: Literal["constant", "cosine"] = "constant"


class InferSettings(Settings):
    """The live inference runtime: which engine runs which model file, on how many threads."""

    runtime: Literal["torch", "onnx"] = "onnx"
    # A .pt checkpoint for runtime "torch", an exported .onnx for runtime "onnx".
    model_path: str = Field("models/behi.onnx", min_length=1)
    threads: int = Field(2, ge=1, le=256)


# The estimate service's trigger modes (EstimateSettings.mode; services/estimate/policy.py).
TriggerMode = Literal["hardware", "network_ttc", "confidence", "deadline"]
TRIGGER_MODES: tuple[TriggerMode, ...] = ("hardware", "network_ttc", "confidence", "deadline")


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
    # "line": the paper's x = b0 + b1 t; "drag" (ours): the same line on the clock on which
    # the flight is uniform under the ball's quadratic drag (services/estimate/wls.py
    # DragWarp): the impact is read where the ball has flown to the rail plane. "drag" has
    # the lower impact error in every mode; "line" caught as many shots or one more in the
    # demo (docs/perception.md), so the paper's "line" stays the default.
    motion_model: Literal["line", "drag"] = "line"
    # The impact time is the mean of t + ttc over every prediction since the trigger (0, the
    # paper) or over the latest K (ours): the network's TTC improves as the ball nears.
    impact_window: int = Field(0, ge=0, le=1000)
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
    # Drop a decision that comes after its own estimated impact (the move could only leave
    # the rail off-centre for the next shot). Off only for benchmarks with untrained models.
    drop_late_decisions: bool = True


DvxplorerReadoutFps = Literal[
    "CONSTANT_100",
    "CONSTANT_200",
    "CONSTANT_500",
    "CONSTANT_1000",
    "CONSTANT_LOSSY_2000",
    "CONSTANT_LOSSY_5000",
    "CONSTANT_LOSSY_10000",
    "VARIABLE_2000",
    "VARIABLE_5000",
    "VARIABLE_10000",
    "VARIABLE_15000",
]


class SourceSettings(Settings):
    """Where the sensor's events come from (services/sensor/sources.py, docs/sources.md).

    Every source delivers events on the host's wall clock in microseconds (the rig clock of
    every `*_us` field); a source with its own clock maps it.
    """

    # sim: the simulated launcher and camera (FireShot requests); dataset: the shots of an
    # `evcatcher dataset` directory or one shot file, back to back; aedat4: a DV recording;
    # dvxplorer: a live camera through dv-processing.
    kind: Literal["sim", "dataset", "aedat4", "dvxplorer"] = "sim"
    # The dataset directory, shot file or AEDAT4 recording (dataset and aedat4 only).
    path: str | None = None
    # recorded: replay on the wall clock at the recorded pace; fast: as fast as the sensor
    # can read (event times then run ahead of the wall clock, see docs/sources.md).
    pace: Literal["recorded", "fast"] = "recorded"
    # dataset: the pause between one shot's last event and the next shot's first.
    shot_gap_s: float = Field(0.5, ge=0, le=60.0)
    # dataset, aedat4: the replay starts once a liveliness token of each of these is up
    # (`evcatcher/<rig>/alive/<name>/*`, e.g. ["infer", "estimate"]), so no shot is played to
    # a service still loading; after replay_wait_s it starts anyway, with a warning.
    replay_after: tuple[str, ...] = ()
    replay_wait_s: float = Field(60.0, ge=0, le=3600.0)
    # dvxplorer: the camera's serial number (None: the first camera found).
    camera_serial: str | None = Field(None, min_length=1, max_length=64)
    # dvxplorer settings applied through dv-processing (None: the camera's own default).
    contrast_threshold_on: int | None = Field(None, ge=1, le=255)
    contrast_threshold_off: int | None = Field(None, ge=1, le=255)
    readout_fps: DvxplorerReadoutFps | None = None
    flip_horizontal: bool = False
    flip_vertical: bool = False
    # dvxplorer: timestamp the SIGNAL_IN line's rising edges (the photoresistor wired to the
    # camera's sync connector) as the source's own trigger.
    signal_in_trigger: bool = True
    # dvxplorer: the camera clock is mapped onto the host's with the minimum of
    # (arrival - event time) over this long (follows the crystals' drift).
    clock_window_s: float = Field(2.0, gt=0, le=600.0)

    @model_validator(mode="after")
    def _path(self) -> SourceSettings:
        if self.kind in ("dataset", "aedat4") and not self.path:
            raise ValueError(f"source.kind {self.kind!r} needs source.path")
        for name in self.replay_after:
            if not re.match(r"^[A-Za-z0-9_-]+$", name):
                raise ValueError(f"replay_after: {name!r} must be letters, digits, '-' or '_'")
        return self


class TriggerSettings(Settings):
    """Where the sensor's shot start comes from (services/sensor/triggers.py)."""

    # "source": the source's own trigger (the simulated pulse, a recording's trigger stream,
    # the camera's SIGNAL_IN); "gpio": the photoresistor on a GPIO line ([gpio_trigger]);
    # "activity": a software trigger from event activity, for rigs without a photoresistor.
    kind: Literal["source", "gpio", "activity"] = "source"
    # Activity: events are counted per square cell of this size inside the region
    # (x0, y0, width, height; None: the whole sensor), in 1 ms bins.
    activity_cell_px: int = Field(16, ge=1, le=512)
    activity_region_px: tuple[int, int, int, int] | None = None
    # A shot fires when one cell counts at least activity_events in the last activity_window_s
    # after that cell stayed below activity_quiet_events per window for activity_quiet_s.
    activity_window_s: float = Field(0.003, ge=0.001, le=0.1)
    activity_events: int = Field(8, ge=1, le=1_000_000)
    activity_quiet_events: int = Field(5, ge=1, le=1_000_000)
    activity_quiet_s: float = Field(0.05, ge=0, le=10.0)
    # No second shot this long after one fired (a flight lasts up to ~0.5 s).
    activity_holdoff_s: float = Field(1.0, ge=0, le=60.0)

    @model_validator(mode="after")
    def _activity(self) -> TriggerSettings:
        if self.activity_quiet_events > self.activity_events:
            raise ValueError("activity_quiet_events is above activity_events")
        region = self.activity_region_px
        if region is not None and (min(region[:2]) < 0 or min(region[2:]) < 1):
            raise ValueError(
                f"activity_region_px {region} must be (x0 >= 0, y0 >= 0, width >= 1, height >= 1)"
            )
        return self


class GpioTriggerSettings(Settings):
    """The launcher's photoresistor pulse on a GPIO line (libgpiod v2), see docs/wiring.md.

    The line has no default: a rig that uses `trigger.kind = "gpio"` names its line (find it
    with `gpioinfo`), so an unconfigured rig cannot listen on some other device's pin.
    """

    chip_path: str = Field("/dev/gpiochip0", min_length=1)
    line_offset: int | None = Field(None, ge=0, le=4095)
    # The comparator's output edge that marks the ball leaving the launcher.
    edge: Literal["rising", "falling", "both"] = "rising"
    # Invert the line in the kernel (an open-collector comparator pulls the line low).
    active_low: bool = False
    bias: Literal["as_is", "disabled", "pull_up", "pull_down"] = "as_is"
    # Edges closer than this to the previous edge are contact/comparator bounce (software
    # debounce on the kernel's raw edge timestamps, so the leading edge keeps its time).
    debounce_s: float = Field(0.002, ge=0, le=1.0)
    # At most one trigger this close together: one shot, one trigger.
    holdoff_s: float = Field(0.100, ge=0, le=60.0)
    # The kernel's timestamp clock; monotonic timestamps are mapped onto the wall clock.
    event_clock: Literal["monotonic", "realtime"] = "monotonic"


class FestoSettings(Settings):
    """The Festo CMMP-AS controller: position-record bits, start strobe, motion complete.

    Line offsets are on `chip_path` (see docs/wiring.md); the required ones have no default,
    so a rig with `actuate.driver = "festo"` must name them. Output lines are driven ACTIVE
    for a set bit / an asserted signal, inputs are read as ACTIVE when the controller's
    output is on; `*_active_low` inverts them in the kernel for an inverting interface board.
    """

    chip_path: str = Field("/dev/gpiochip0", min_length=1)
    # Position-record number in binary, least significant bit first.
    record_bit_lines: tuple[int, ...] = ()
    start_line: int | None = Field(None, ge=0, le=4095)
    enable_line: int | None = Field(None, ge=0, le=4095)
    # Held ACTIVE while the axis may move; a halt drops it (the controller's stop input is
    # wired so that a low level or a broken wire stops the axis).
    stop_line: int | None = Field(None, ge=0, le=4095)
    motion_complete_line: int | None = Field(None, ge=0, le=4095)
    ready_line: int | None = Field(None, ge=0, le=4095)
    error_line: int | None = Field(None, ge=0, le=4095)
    outputs_active_low: bool = False
    inputs_active_low: bool = False
    # Record number of table index 0; record 0 is usually homing on a CMMP-AS.
    first_record: int = Field(1, ge=0, le=255)
    homing_record: int = Field(0, ge=0, le=255)
    # Record bits stand this long before the start strobe rises, which is held strobe_s.
    settle_s: float = Field(0.002, ge=0, le=0.1)
    strobe_s: float = Field(0.005, gt=0, le=0.5)
    # Motion complete must drop (start acknowledged) within this after the strobe rises,
    # and come back within the record's planned move time plus motion_timeout_s.
    start_ack_timeout_s: float = Field(0.050, gt=0, le=5.0)
    motion_timeout_s: float = Field(0.100, gt=0, le=60.0)
    homing_timeout_s: float = Field(30.0, gt=0, le=600.0)
    ready_timeout_s: float = Field(2.0, gt=0, le=60.0)
    # What the driver does once the lines are up: home then centre, only centre, or nothing
    # (the axis is known to rest at the centre).
    startup: Literal["home", "centre", "none"] = "home"

    @field_validator("record_bit_lines")
    @classmethod
    def _bit_lines(cls, value: tuple[int, ...]) -> tuple[int, ...]:
        if len(value) > 8:
            raise ValueError(f"{len(value)} record bit lines; a record number has at most 8 bits")
        if any(not 0 <= offset <= 4095 for offset in value):
            raise ValueError(f"line offsets must be in 0 .. 4095, got {value}")
        return value

    def lines(self) -> dict[str, int]:
        """Every configured line by setting name (record bits as record_bit_lines[i])."""
        named: dict[str, int] = {
            f"record_bit_lines[{i}]": offset for i, offset in enumerate(self.record_bit_lines)
        }
        for name in (
            "start_line",
            "enable_line",
            "stop_line",
            "motion_complete_line",
            "ready_line",
            "error_line",
        ):
            offset = getattr(self, name)
            if offset is not None:
                named[name] = offset
        return named

    @model_validator(mode="after")
    def _distinct(self) -> FestoSettings:
        owners: dict[int, str] = {}
        for name, offset in self.lines().items():
            if offset in owners:
                raise ValueError(f"{name} and {owners[offset]} are both line {offset}")
            owners[offset] = name
        if self.record_bit_lines and self.homing_record >= 1 << len(self.record_bit_lines):
            raise ValueError(
                f"homing_record {self.homing_record} does not fit in "
                f"{len(self.record_bit_lines)} record bit lines"
            )
        if self.homing_record == self.first_record:
            raise ValueError(f"homing_record and first_record are both record {self.first_record}")
        return self


class ActuateSettings(Settings):
    """The actuate service: which rail it drives and what it refuses."""

    driver: Literal["sim", "festo"] = "sim"
    # A command older than this when it arrives is refused (the ball has moved on).
    max_command_age_s: float = Field(0.050, gt=0, le=5.0)
    # Carriage position published this often while moving (and 10 Hz at rest).
    state_rate_hz: float = Field(100.0, gt=0, le=1000.0)
    # The watchdog: once a Heartbeat of the estimate service was seen, a silence this long
    # trips it (safe_action; commands refused) until heartbeats come back (docs/safety.md).
    watchdog_s: float = Field(0.5, gt=0, le=60.0)
    # What the rail does when the watchdog trips or the estimate gives a shot up: "hold"
    # stops the carriage where it is; "centre" stops it and brings it back to the centre.
    safe_action: Literal["hold", "centre"] = "hold"
    # Soft limits of the commanded records, |x| <= soft_limit_m (None: rail.half_span_m).
    # A target beyond soft limit + the net's width is refused as bad data; one inside goes
    # to the nearest record within the soft limits (docs/safety.md).
    soft_limit_m: float | None = Field(None, gt=0)


class RigConfig(Settings):
    """One rig: its name (scopes its zenoh keys), seed, and every part's settings."""

    name: str = Field("sim", pattern=r"^[A-Za-z0-9_-]+$")
    seed: int = Field(0, ge=0)
    ball: BallSettings = BallSettings()
    launcher: LauncherSettings = LauncherSettings()
    flight: FlightSettings = FlightSettings()
    camera: CameraSettings = CameraSettings()
    events: EventSettings = EventSettings()
    frames: FrameSettings = FrameSettings()
    mocap: MocapSettings = MocapSettings()
    behi: BehiSettings = BehiSettings()
    rail: RailSettings = RailSettings()
    infer: InferSettings = InferSettings()
    estimate: EstimateSettings = EstimateSettings()
    actuate: ActuateSettings = ActuateSettings()
    source: SourceSettings = SourceSettings()
    trigger: TriggerSettings = TriggerSettings()
    gpio_trigger: GpioTriggerSettings = GpioTriggerSettings()
    festo: FestoSettings = FestoSettings()
    hosts: dict[str, HostSettings] = Field(default_factory=lambda: {"local": HostSettings()})

    @model_validator(mode="after")
    def _placement(self) -> RigConfig:
        placed: dict[str, str] = {}
        for host, settings in self.hosts.items():
            if not re.match(r"^[A-Za-z0-9_-]+$", host):
                raise ValueError(f"host name {host!r} must be letters, digits, '-' or '_'")
            for service in settings.services:
                if service in placed:
                    raise ValueError(
                        f"service {service!r} is placed on both {placed[service]!r} and {host!r}"
                    )
                placed[service] = host
        return self


def _describe(error: ValidationError, source: str) -> str:
    lines = [f"invalid configuration in {source}:"]
    for item in error.errors():
        where = ".".join(str(part) for part in item["loc"]) or "(top level)"
        message = item["msg"]
        if item["type"] == "extra_forbidden":
            message = "unknown setting"
        lines.append(f"  {where}: {message}")
    return "\n".join(lines)


def parse_config(data: dict[str, Any], *, source: str = "<dict>") -> RigConfig:
    """Validate a nested mapping of settings; raise ConfigError naming each bad setting."""
    try:
        return RigConfig.model_validate(data)
    except ValidationError as error:
        raise ConfigError(_describe(error, source)) from None


def _parse_override(text: str) -> tuple[list[str], Any]:
    if "=" not in text:
        raise ConfigError(f"override {text!r} is not of the form section.key=value")
    key, raw = text.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # a bare word: let the model decide whether a string fits
    return key.strip().split("."), value


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Apply `section.key=value` overrides (TOML values) to a nested mapping, in place."""
    for text in overrides:
        path, value = _parse_override(text)
        node = data
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"override {text!r}: {part!r} is not a table")
        node[path[-1]] = value
    return data


def load_config(path: Path | str | None = None, overrides: list[str] | None = None) -> RigConfig:
    """Read a rig TOML file (or the defaults when path is None) and apply overrides."""
    data: dict[str, Any] = {}
    source = "defaults"
    if path is not None:
        path = Path(path)
        source = str(path)
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ConfigError(f"configuration file not found: {path}") from None
        except tomllib.TOMLDecodeError as error:
            raise ConfigError(f"{path} is not valid TOML: {error}") from None
    apply_overrides(data, overrides or [])
    if overrides:
        source += " with the --set overrides"
    return parse_config(data, source=source)
