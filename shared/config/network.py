"""The hosts of a deployment: which services each runs, its zenoh links and security."""

from __future__ import annotations

import ipaddress
import re
from typing import Literal

from pydantic import Field, field_validator, model_validator

from shared.config.base import Settings

_ENDPOINT = re.compile(r"^(tcp|udp|tls|quic)/(\[[0-9A-Fa-f:]+\]|[A-Za-z0-9.-]+):(\d{1,5})$")
ServiceName = Literal["sensor", "infer", "estimate", "actuate", "viz"]
SERVICE_NAMES: tuple[ServiceName, ...] = ("sensor", "infer", "estimate", "actuate", "viz")
# The services a host's `one_process` runs in one process, in the order they start there
# (each after those it waits for). viz stays apart: its drawing would hold the interpreter
# that the decision path runs in.
ONE_PROCESS_SERVICES: tuple[ServiceName, ...] = ("actuate", "estimate", "infer", "sensor")


def _check_endpoint(endpoint: str) -> str:
    match = _ENDPOINT.match(endpoint)
    if match is None or not 0 < int(match.group(3)) < 65536:
        raise ValueError(
            f"endpoint {endpoint!r} is not PROTOCOL/HOST:PORT with protocol tcp, udp, tls or quic"
        )
    return endpoint


def is_loopback(endpoint: str) -> bool:
    """Whether an endpoint's address is this machine's loopback (127.0.0.0/8, ::1, localhost):
    nothing beyond the machine can reach a router listening there."""
    match = _ENDPOINT.match(endpoint)
    if match is None:
        return False
    address = match.group(2).strip("[]")
    if address == "localhost":
        return True
    try:
        return ipaddress.ip_address(address).is_loopback
    except ValueError:  # a host name: it may resolve to any interface
        return False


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


class DashboardSettings(Settings):
    """Where `evcatcher viz --serve` hosts the web dashboard of this host.

    The web viewer (HTTP) and its data server (rerun's gRPC proxy) both listen on bind_ip.
    Loopback by default, like the zenoh links: the dashboard shows the ball and the rail to
    whoever reaches the port, so serving it on a network is a choice written in the config.
    """

    # 127.0.0.1: this machine only; 0.0.0.0: every interface (a headless Jetson whose
    # dashboard a laptop opens); or one interface's address.
    bind_ip: str = "127.0.0.1"
    web_port: int = Field(9090, ge=1, le=65535)
    grpc_port: int = Field(9876, ge=1, le=65535)
    # What the data server keeps for a browser that joins late (the oldest data goes first):
    # a shot is ~2 MiB of BEHIs and plots, so 64 MiB is the last ~30 shots, a second to replay.
    server_memory_mib: int = Field(64, ge=8, le=65536)

    @field_validator("bind_ip")
    @classmethod
    def _ip(cls, value: str) -> str:
        try:
            ipaddress.ip_address(value)
        except ValueError:
            raise ValueError(f"bind_ip {value!r} is not an IP address") from None
        return value

    @model_validator(mode="after")
    def _ports(self) -> DashboardSettings:
        if self.web_port == self.grpc_port:
            raise ValueError(f"web_port and grpc_port are both {self.web_port}")
        return self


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
    # How long a service waits for the host's router to answer.
    connect_timeout_s: float = Field(10.0, ge=0, le=3600)
    # How the services of this host reach each other: "peer" links them directly on loopback
    # (one hop per message; the router still carries discovery, tools and other hosts),
    # "router" sends everything through the router (the only way its access policy and
    # logins see every message), "auto" is "router" on a secured host, "peer" otherwise.
    links: Literal["auto", "peer", "router"] = "auto"
    # Security (docs/security.md); all off by default, where everything stays on loopback.
    tls: TlsSettings | None = None
    auth: AuthSettings | None = None
    # The router forwards only what shared/session.py's access policy allows: only estimate
    # publishes rail commands, only actuate receives them. Needs auth (the identities).
    access_control: bool = False
    # The web dashboard (`evcatcher viz --serve`) of this host.
    dashboard: DashboardSettings = DashboardSettings()
    # A router listening beyond loopback lets whoever reaches the address publish rail
    # commands unless its links are TLS with logins and the access policy; such a listen is
    # refused without those three, unless this says to listen so anyway (a closed lab LAN).
    allow_insecure_listen: bool = False

    @field_validator("listen", "connect")
    @classmethod
    def _endpoints(cls, value: tuple[str, ...]) -> tuple[str, ...]:
        return tuple(_check_endpoint(item) for item in value)

    @property
    def guarded(self) -> bool:
        """Whether the router guards its links in any way: TLS, logins or access control."""
        return self.tls is not None or self.auth is not None or self.access_control

    @property
    def peer_links(self) -> bool:
        """Whether the host's services link to each other directly (see `links`)."""
        return self.links == "peer" or (self.links == "auto" and not self.guarded)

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
        exposed = [e for e in self.listen if not is_loopback(e)]
        secured = self.tls is not None and self.auth is not None and self.access_control
        if exposed and not secured and not self.allow_insecure_listen:
            raise ValueError(
                f"listen {', '.join(exposed)} reaches beyond this machine without [tls], "
                "[auth] and access_control = true, so anyone who can reach it could move the "
                "rail (docs/security.md); secure it, listen on 127.0.0.1, or set "
                "allow_insecure_listen = true"
            )
        if self.links == "peer" and self.guarded:
            raise ValueError(
                'links = "peer" would let the services talk past the router\'s TLS, logins and '
                'access policy: a secured host needs links = "router" (or "auto")'
            )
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
    # True: this host's sensor, infer, estimate and actuate run in one process on one zenoh
    # session (services/together.py), so a message between them is delivered inside the
    # session instead of crossing between processes (docs/services.md measures both). They
    # still talk only through their zenoh keys, and every other process and host sees each
    # message. The cost: one crash ends all four (the launcher restarts them together).
    # False: one process per service.
    one_process: bool = False

    @property
    def processes(self) -> tuple[tuple[ServiceName, ...], ...]:
        """The services of each process the host runs (in start order within one)."""
        if not self.one_process:
            return tuple((service,) for service in self.services)
        together = tuple(s for s in ONE_PROCESS_SERVICES if s in self.services)
        alone = tuple((s,) for s in self.services if s not in together)
        return ((together,) if together else ()) + alone

    @model_validator(mode="after")
    def _one_session(self) -> HostSettings:
        if self.one_process and self.network.guarded:
            raise ValueError(
                "one_process puts the services on one zenoh session with one login, and a "
                "secured host's router tells them apart by their logins (docs/security.md): "
                "a secured host runs one process per service"
            )
        return self
