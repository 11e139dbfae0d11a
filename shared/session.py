"""Zenoh sessions for every program: one helper, the same flags, multicast off unless asked.

Each host runs one router (started by `evcatcher up`) that listens on the host's endpoints and
connects to the other hosts' routers; the tools connect to it as clients, the services as clients
or, with peer links (network.links), as peers that also link to each other directly.

A secured host (docs/security.md) adds TLS with certificates on both ends, a zenoh login per
identity, and the router's access policy built here from the rig's topology
(shared/topology.py): only estimate publishes rail commands (and the heartbeat), only actuate
receives them. The identity of a
service is its name: the common name of its certificate and its zenoh user.
"""

from __future__ import annotations

import json
import os
import re
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from shared.config import SERVICE_NAMES, NetworkSettings, RigConfig
from shared.errors import EvcatcherError
from shared.keys import Keys
from shared.topology import OPERATOR, TOPICS
from shared.wire import MAX_PAYLOAD_BYTES

# Every message kind zenoh 1.x access control filters.
_ALL_MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
)


class SessionError(EvcatcherError):
    """A zenoh session could not be opened with the configured endpoints."""


def router_identity(host: str) -> str:
    """The identity of a host's router: its certificate's common name and its zenoh user."""
    return f"router-{host}"


@dataclass(frozen=True)
class ProtectedKey:
    """A key only some identities may publish on and only some may receive."""

    key: str
    publishers: tuple[str, ...]
    receivers: tuple[str, ...]


def protected_keys(keys: Keys) -> tuple[ProtectedKey, ...]:
    """The protected topics' keys (those that move or stop the rail, shared/topology.py) and
    who may use them; the rest is open to every identity of the rig."""
    return tuple(
        ProtectedKey(keys.of(topic), publishers=topic.publishers, receivers=topic.receivers)
        for topic in TOPICS
        if topic.receivers is not None
    )


def access_policy(rig: str, hosts: Iterable[str], *, tls: bool) -> dict[str, Any]:
    """The zenoh `access_control` table of every router of a rig.

    Deny by default; every known identity (the services, the operator, the rig's routers)
    may use the rig's keys; explicit denies, which win over allows, keep the protected keys
    to their publishers (ingress puts) and receivers (their subscriptions, and the router's
    egress puts, which also stop a wildcard subscriber). Routers are not restricted: each
    filters its own clients, and a put arriving from another host was filtered there.
    A service's subject matches its zenoh user and, on TLS links, its certificate's common
    name too; a router's subject matches its certificate (its user without TLS).
    """
    keys = Keys(rig)
    services = (*SERVICE_NAMES, OPERATOR)
    routers = tuple(router_identity(h) for h in hosts)

    def subject(identity: str) -> dict[str, Any]:
        entry: dict[str, Any] = {"id": identity, "usernames": [identity]}
        if tls:
            entry["cert_common_names"] = [identity]
        if tls and identity in routers:
            # A zenoh login only goes from the opener to the listener: the router that opened
            # a link to another host's router knows that router by its certificate alone.
            del entry["usernames"]
        return entry

    rules: list[dict[str, Any]] = [
        {
            "id": "rig",
            "messages": list(_ALL_MESSAGES),
            "flows": ["ingress", "egress"],
            "permission": "allow",
            "key_exprs": [keys.all],
        }
    ]
    policies: list[dict[str, Any]] = [{"rules": ["rig"], "subjects": [*services, *routers]}]
    for protected in protected_keys(keys):
        name = protected.key.rsplit("/", 1)[-1]
        rules.append(
            {
                "id": f"publish-{name}",
                "messages": ["put", "delete"],
                "flows": ["ingress"],
                "permission": "deny",
                "key_exprs": [protected.key],
            }
        )
        rules.append(
            {
                "id": f"subscribe-{name}",
                "messages": ["declare_subscriber"],
                "flows": ["ingress"],
                "permission": "deny",
                "key_exprs": [protected.key],
            }
        )
        rules.append(
            {
                "id": f"deliver-{name}",
                "messages": ["put", "delete"],
                "flows": ["egress"],
                "permission": "deny",
                "key_exprs": [protected.key],
            }
        )
        not_publishers = [s for s in services if s not in protected.publishers]
        not_receivers = [s for s in services if s not in protected.receivers]
        policies.append({"rules": [f"publish-{name}"], "subjects": not_publishers})
        policies.append(
            {"rules": [f"subscribe-{name}", f"deliver-{name}"], "subjects": not_receivers}
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": [subject(identity) for identity in (*services, *routers)],
        "policies": policies,
    }


def _setting(host: str | None, name: str) -> str:
    return f"hosts.{host}.network.{name}" if host else f"network.{name}"


def _existing(path: Path, *, setting: str, what: str) -> str:
    if not path.is_file():
        raise SessionError(
            f"{setting}: {what} {path} does not exist (deploy/certs/make-certs.sh makes it)"
        )
    return str(path)


def _password(credentials: Path, user: str, *, setting: str) -> str:
    """The password of `user` in a zenoh dictionary file (`user:password` lines)."""
    try:
        lines = credentials.read_text().splitlines()
    except OSError as error:
        raise SessionError(f"{setting}: cannot read {credentials}: {error.strerror}") from None
    for number, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        name, colon, password = line.partition(":")
        if not colon or not name or not password:
            raise SessionError(f"{setting}: {credentials} line {number} is not user:password")
        if name == user:
            return password
    raise SessionError(f"{setting}: {credentials} has no line for user {user!r}")


def _secure(
    conf: zenoh.Config,
    network: NetworkSettings,
    *,
    identity: str,
    host: str | None,
    router: bool,
) -> None:
    """TLS with this identity's certificate and the zenoh login of this identity."""
    if network.tls is not None:
        setting = _setting(host, "tls")
        directory = Path(network.tls.certificates_dir)
        certificate = _existing(
            directory / f"{identity}.pem",
            setting=f"{setting}.certificates_dir",
            what=f"the certificate of {identity}",
        )
        key = _existing(
            directory / f"{identity}.key",
            setting=f"{setting}.certificates_dir",
            what=f"the private key of {identity}",
        )
        tls: dict[str, Any] = {
            "root_ca_certificate": _existing(
                Path(network.tls.ca_certificate_file),
                setting=f"{setting}.ca_certificate_file",
                what="the CA certificate",
            ),
            "enable_mtls": True,
            "verify_name_on_connect": True,
            "connect_certificate": certificate,
            "connect_private_key": key,
        }
        if router:
            tls |= {"listen_certificate": certificate, "listen_private_key": key}
        conf.insert_json5("transport/link/tls", json.dumps(tls))
    if network.auth is not None:
        setting = _setting(host, "auth.credentials_file")
        credentials = Path(network.auth.credentials_file)
        _existing(credentials, setting=setting, what="the credentials file")
        usrpwd: dict[str, Any] = {
            "user": identity,
            "password": _password(credentials, identity, setting=setting),
        }
        if router:
            usrpwd["dictionary_file"] = str(credentials)
        conf.insert_json5("transport/auth/usrpwd", json.dumps(usrpwd))


def _base_config(network: NetworkSettings) -> zenoh.Config:
    try:
        conf = (
            zenoh.Config.from_file(network.zenoh_config_file)
            if network.zenoh_config_file
            else zenoh.Config()
        )
    except Exception as error:  # zenoh raises ZError with the parser's message
        raise SessionError(f"zenoh configuration {network.zenoh_config_file}: {error}") from None
    conf.insert_json5("scouting/multicast/enabled", json.dumps(network.multicast_scouting))
    # zenoh would reassemble messages up to 1 GiB before a service could refuse them; no
    # message of ours is larger than the wire's own limit.
    conf.insert_json5("transport/link/rx/max_message_size", json.dumps(MAX_PAYLOAD_BYTES))
    return conf


def _local(endpoint: str) -> str:
    """The address a client on the same host uses to reach an endpoint the router listens on."""
    return endpoint.replace("/0.0.0.0:", "/127.0.0.1:").replace("/[::]:", "/[::1]:")


def router_config(
    network: NetworkSettings, *, host: str | None = None, rig: RigConfig | None = None
) -> zenoh.Config:
    """Configuration of a host's router: listens on network.listen, connects to network.connect.

    A secured host's router needs its `host` name (its identity router-<host>) and, with
    access control on, the `rig` whose keys and hosts the policy covers.
    """
    conf = _base_config(network)
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", json.dumps(list(network.listen)))
    conf.insert_json5("connect/endpoints", json.dumps(list(network.connect)))
    if network.guarded:
        if host is None:
            raise SessionError("the router of a host with [tls] or [auth] needs its host name")
        _secure(conf, network, identity=router_identity(host), host=host, router=True)
    if network.access_control:
        if rig is None:
            raise SessionError("a router with access_control needs the rig it guards")
        policy = access_policy(rig.name, rig.hosts, tls=network.tls is not None)
        conf.insert_json5("access_control", json.dumps(policy))
    return conf


def client_config(
    network: NetworkSettings,
    *,
    identity: str = OPERATOR,
    host: str | None = None,
    connect_timeout_s: float | None = None,
) -> zenoh.Config:
    """Configuration of a service or a tool: a client of its host's router.

    On a secured host the session logs in as `identity` (a service passes its name; tools such
    as status, record or estop are the operator) with that identity's certificate and
    password; `host` only makes error messages name the setting. A tool passes its own
    `connect_timeout_s` (its --timeout) in place of network.connect_timeout_s, which is how
    long a service waits for a router that starts after it.
    """
    if not network.listen:
        raise SessionError("the host's network.listen is empty: services have no router to reach")
    conf = _base_config(network)
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", json.dumps([_local(e) for e in network.listen]))
    # A service may start before its router (systemd, a launcher on another terminal).
    timeout_s = network.connect_timeout_s if connect_timeout_s is None else connect_timeout_s
    conf.insert_json5("connect/timeout_ms", json.dumps(round(timeout_s * 1000)))
    if network.guarded:
        _secure(conf, network, identity=identity, host=host, router=False)
    return conf


def service_config(
    network: NetworkSettings, *, identity: str, host: str | None = None
) -> zenoh.Config:
    """Configuration of a service: a client of its host's router or, with peer links
    (network.links), a peer that also listens on loopback, so that the host's other services,
    told where by zenoh's gossip through the router, link to it directly and each message
    takes one hop. Other hosts and the tools are still reached through the router."""
    conf = client_config(network, identity=identity, host=host)
    if network.peer_links:
        loopback = "[::1]" if all("[::1]" in _local(e) for e in network.listen) else "127.0.0.1"
        conf.insert_json5("mode", '"peer"')
        conf.insert_json5("listen/endpoints", json.dumps([f"tcp/{loopback}:0"]))
        # As a client does: fail when the router does not answer in time, not retry forever.
        conf.insert_json5("connect/exit_on_failure", "true")
    return conf


# zenoh's errors end with where in its Rust sources they were raised: no help to a user.
_RUST_PLACE = re.compile(r"\s*\bat /\S+\.rs:\d+\.?")
_IN_USE = re.compile(r"bound to (\S+?/\S+?:(\d+)).*Address already in use")


def _plain(error: BaseException) -> str:
    """A zenoh error's message without the Rust source places."""
    return _RUST_PLACE.sub("", str(error)).strip().rstrip(".")


def port_holder(port: int) -> str | None:
    """`pid 123 (evcatcher demo ...)`: the process listening on a local TCP port (Linux /proc),
    or None where it cannot be found (another user's process, another system)."""
    inodes: set[str] = set()
    for table in ("/proc/net/tcp", "/proc/net/tcp6"):
        try:
            with open(table) as rows:
                for row in list(rows)[1:]:
                    fields = row.split()
                    if fields[3] == "0A" and int(fields[1].rsplit(":", 1)[1], 16) == port:
                        inodes.add(fields[9])
        except (OSError, IndexError, ValueError):
            continue
    if not inodes:
        return None
    sockets = {f"socket:[{inode}]" for inode in inodes}

    def link(path: str) -> str:
        try:
            return os.readlink(path)
        except OSError:  # closed meanwhile (the listing's own descriptor, for one)
            return ""

    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            fds = os.listdir(f"/proc/{pid}/fd")
            if any(link(f"/proc/{pid}/fd/{fd}") in sockets for fd in fds):
                with open(f"/proc/{pid}/cmdline", "rb") as cmdline:
                    command = cmdline.read().replace(b"\0", b" ").decode(errors="replace").strip()
                return f"pid {pid} ({command[:120]})"
        except OSError:  # another user's process, or one that ended
            continue
    return None


def open_session(conf: zenoh.Config, *, what: str) -> zenoh.Session:
    """Open a session, turning zenoh's errors into a SessionError that says which one failed
    and why, in words: the port a router cannot listen on and what holds it, the router a
    client could not reach and for how long it tried."""
    try:
        return zenoh.open(conf)
    except Exception as error:
        text = _plain(error)
    in_use = _IN_USE.search(text)
    if in_use is not None:
        holder = port_holder(int(in_use.group(2)))
        held = f"{holder} listens there" if holder else "another process listens there"
        raise SessionError(
            f"{what}: cannot open the zenoh session: cannot listen on {in_use.group(1)}: "
            f"the port is in use ({held}; "
            "another demo or rig?); stop it, or listen elsewhere with "
            "--set 'hosts.<host>.network.listen=[\"tcp/127.0.0.1:PORT\"]'"
        )
    if "Unable to connect to any of" in text:
        endpoints = json.loads(conf.get_json("connect/endpoints"))
        timeout_ms = json.loads(conf.get_json("connect/timeout_ms"))
        within = f" within {timeout_ms / 1000:g} s" if isinstance(timeout_ms, int) else ""
        # zenoh says the same whether nobody listens or a secured router refused the login.
        secured = any(e.startswith("tls/") for e in endpoints)
        why = (
            "is the rig up, and does its router take this identity's certificate and login?"
            if secured or json.loads(conf.get_json("transport/auth/usrpwd/user"))
            else "is the rig up?"
        )
        raise SessionError(
            f"{what}: cannot open the zenoh session: nothing answered at "
            f"{', '.join(endpoints)}{within} ({why})"
        )
    raise SessionError(f"{what}: cannot open the zenoh session: {text}")


def wait_for_liveliness(
    session: zenoh.Session,
    key_expr: str,
    expected: set[str] | None = None,
    *,
    timeout_s: float,
    give_up: Callable[[], bool] | None = None,
) -> set[str]:
    """Block until liveliness tokens with every key in `expected` are alive (or, with no
    `expected`, any token matching key_expr), or time out, or `give_up()` (asked a few
    times a second, e.g. "a child process died") says to stop.

    Returns the keys seen alive. Never sleeps blindly: it waits on liveliness samples.
    """
    seen: set[str] = set()
    done = threading.Event()
    lock = threading.Lock()

    def on_sample(sample: Any) -> None:
        with lock:
            key = str(sample.key_expr)
            if sample.kind == zenoh.SampleKind.PUT:
                seen.add(key)
            else:
                seen.discard(key)
            if (expected is None and seen) or (expected is not None and expected <= seen):
                done.set()

    subscriber = session.liveliness().declare_subscriber(key_expr, on_sample, history=True)
    deadline = time.monotonic() + timeout_s
    try:
        while not done.wait(min(0.2, max(0.0, deadline - time.monotonic()))):
            if time.monotonic() >= deadline or (give_up is not None and give_up()):
                break
    finally:
        subscriber.undeclare()
    with lock:
        return set(seen)


def now_ns() -> int:
    """Wall-clock time in ns, the clock of every `*_ns` stamp."""
    return time.time_ns()
