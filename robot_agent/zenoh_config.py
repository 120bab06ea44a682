"""Zenoh session settings -> ``zenoh.Config``.

Default: a peer listening on loopback only, multicast scouting off, so a laptop needs no
router and nothing is exposed to the network. Real deployments set ``connect`` to a router
(``tcp/<host>:7447``, ``tls/<host>:7447``), optionally with user/password or TLS; the
accepting side adds an ``access_control`` section (``robot_agent/zenoh_acl.py``), either
given as a mapping or taken from a Zenoh config file (the router's, for one definition).
Config values are JSON5 text (``insert_json5("mode", '"peer"')``).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import zenoh

Mode = Literal["peer", "client", "router"]
MODES: tuple[Mode, ...] = ("peer", "client", "router")
DEFAULT_PORT = 7447
#: Where the server listens by default and where agents connect by default.
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"
#: A peer with nothing to listen on still gets an ephemeral loopback port (never all interfaces).
LOOPBACK_EPHEMERAL = "tcp/127.0.0.1:0"
_SCHEMES = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream")


def _check_endpoint(endpoint: str, field_name: str) -> str:
    scheme, sep, rest = endpoint.partition("/")
    if not sep or not rest or scheme not in _SCHEMES:
        raise ValueError(
            f"{field_name}: {endpoint!r} is not a Zenoh endpoint like 'tcp/127.0.0.1:7447' "
            f"(schemes: {', '.join(_SCHEMES)})"
        )
    return endpoint


@dataclass(frozen=True, slots=True)
class ZenohSettings:
    """How to open a Zenoh session.

    ``usrpwd_dictionary_file`` is for the accepting side (a router or the listening server):
    lines ``user:password``. ``tls_cert``/``tls_key`` are this side's certificate and key (a
    listener needs them; a connector only for mutual TLS, ``tls_mtls=True``).
    ``access_control`` is a zenoh ``access_control`` section; ``acl_file`` a Zenoh JSON5
    config file (e.g. the router's) whose ``access_control`` section is used instead.
    """

    mode: Mode = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    username: str | None = None
    password: str | None = field(default=None, repr=False)
    usrpwd_dictionary_file: Path | None = None
    tls_root_ca: Path | None = None
    tls_cert: Path | None = None
    tls_key: Path | None = None
    tls_mtls: bool = False
    access_control: Mapping[str, Any] | None = field(default=None, repr=False)
    acl_file: Path | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {self.mode!r}")
        object.__setattr__(self, "listen", tuple(self.listen))
        object.__setattr__(self, "connect", tuple(self.connect))
        for ep in self.listen:
            _check_endpoint(ep, "listen")
        for ep in self.connect:
            _check_endpoint(ep, "connect")
        if (self.username is None) != (self.password is None):
            raise ValueError("username and password must be given together")
        if (self.tls_cert is None) != (self.tls_key is None):
            raise ValueError("tls_cert and tls_key must be given together")
        if self.mode == "client" and not self.connect and not self.multicast_scouting:
            raise ValueError("a client needs a connect endpoint (or multicast scouting)")
        if self.access_control is not None and self.acl_file is not None:
            raise ValueError("give access_control or acl_file, not both")

    @classmethod
    def server_default(cls, port: int = DEFAULT_PORT) -> ZenohSettings:
        """The server: a peer listening on loopback ``port``."""
        return cls(listen=(f"tcp/127.0.0.1:{port}",))

    @classmethod
    def agent_default(cls, endpoint: str = DEFAULT_ENDPOINT) -> ZenohSettings:
        """A robot or camera: a peer connecting to the server (or a router) at ``endpoint``."""
        return cls(connect=(endpoint,))

    def as_json5(self) -> dict[str, Any]:
        """The config entries this sets, key -> Python value (written out as JSON)."""
        entries: dict[str, Any] = {
            "mode": self.mode,
            "scouting/multicast/enabled": self.multicast_scouting,
        }
        listen = list(self.listen)
        if not listen and self.mode == "peer":
            listen = [LOOPBACK_EPHEMERAL]
        if listen:
            entries["listen/endpoints"] = listen
        if self.connect:
            entries["connect/endpoints"] = list(self.connect)
        if self.username is not None:
            entries["transport/auth/usrpwd/user"] = self.username
            entries["transport/auth/usrpwd/password"] = self.password
        if self.usrpwd_dictionary_file is not None:
            entries["transport/auth/usrpwd/dictionary_file"] = str(self.usrpwd_dictionary_file)
        if self.tls_root_ca is not None:
            entries["transport/link/tls/root_ca_certificate"] = str(self.tls_root_ca)
        if self.tls_cert is not None and self.tls_key is not None:
            entries["transport/link/tls/listen_certificate"] = str(self.tls_cert)
            entries["transport/link/tls/listen_private_key"] = str(self.tls_key)
            if self.tls_mtls:
                entries["transport/link/tls/connect_certificate"] = str(self.tls_cert)
                entries["transport/link/tls/connect_private_key"] = str(self.tls_key)
        if self.tls_mtls:
            entries["transport/link/tls/enable_mtls"] = True
        acl = self.access_control if self.acl_file is None else _acl_of(self.acl_file)
        if acl is not None:
            entries["access_control"] = dict(acl)
        return entries

    def to_config(self) -> zenoh.Config:
        """The config; ``ValueError`` names a bad value or ACL file (zenoh's reason kept)."""
        conf = zenoh.Config()
        for key, value in self.as_json5().items():
            try:
                conf.insert_json5(key, json.dumps(value))
            except zenoh.ZError as err:
                raise ValueError(f"zenoh config {key}: {err}") from None
        return conf

    def open(self) -> zenoh.Session:
        """``zenoh.open(self.to_config())``; use it as a context manager."""
        return zenoh.open(self.to_config())


def _acl_of(path: Path) -> dict[str, Any]:
    """The ``access_control`` section of a Zenoh JSON5 config file, parsed by zenoh itself."""
    try:
        text = zenoh.Config.from_file(str(path)).get_json("access_control")
    except zenoh.ZError as err:
        raise ValueError(f"acl_file {path}: {err}") from None
    acl = json.loads(text)
    if not isinstance(acl, dict) or not acl.get("enabled"):
        raise ValueError(f"acl_file {path}: no enabled access_control section")
    acl_dict: dict[str, Any] = acl
    return acl_dict
