"""Zenoh access control for a site: who may publish, subscribe and hold tokens on which keys.

One definition (:func:`access_control`) feeds both enforcers: the server's own Zenoh session
when it is the router robots connect to (``cnr demo``, ``CNR_ZENOH_ACL_FILE``), and ``zenohd``
in docker-compose (:func:`router_config`, written by ``cnr zenoh-acl``). The section is zenoh
1.10's ``access_control``: rules (messages, flows, key expressions), subjects (user names of
``transport/auth/usrpwd`` and TLS certificate common names) and policies joining them, with
``default_permission: deny``, so a peer that matches no subject (anonymous) gets nothing.

Flows are seen from the enforcing node: *ingress* is what an identity sends to it, *egress*
what it forwards to that identity. A robot's odometry reaches the server only if the server's
``declare_subscriber`` may flow toward the robot (egress) and the robot's ``put`` may come in.
"""

from __future__ import annotations

import json
import os
import re
import secrets
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from robot_agent import wire
from robot_agent.ros2_topics import Topics

Role = Literal["cop", "robber", "camera", "ros2-adapter", "ros2-bridge"]
ROLES: tuple[Role, ...] = ("cop", "robber", "camera", "ros2-adapter", "ros2-bridge")
#: The ROS 2 topics on ``zenoh-bridge-ros2dds`` keys (``<namespace>/<topic>``, the adapter's
#: default names): what the robot sends, what it is sent.
_T = Topics()
ROS2_FROM_ROBOT = (_T.odom, _T.detection, _T.image)
ROS2_TO_ROBOT = (_T.goal, _T.path)
#: The server's identity when it is a client of a router (docker-compose).
SERVER_USER = "server"
#: usrpwd dictionary lines are ``user:password``: neither may hold ``:`` or a line break.
_NAME = re.compile(r"[A-Za-z0-9_.-]{1,64}")
#: What each role publishes under its own ids (``cnr/<site>/<kind>/<id>/<topic>``).
PUBLISHES: dict[Role, tuple[str, ...]] = {
    "cop": ("odom", "detection", "frame"),
    "robber": ("truth",),
    "camera": ("frame",),
    "ros2-adapter": ("odom", "detection", "frame"),  # a cop, speaking for a ROS 2 robot
    "ros2-bridge": (),
}


@dataclass(frozen=True, slots=True)
class Identity:
    """One authenticated agent process: its user name (also its TLS certificate's common
    name), its role, and the ids it speaks for (a cop's robot id; the cameras it runs). A
    ``ros2-adapter`` is a cop whose robot is the ROS 2 one under the namespace named like its
    id (``cop1`` -> ``/cop1``); a ``ros2-bridge`` (``zenoh-bridge-ros2dds``) speaks for the
    namespaces in its ids and touches no cnr key."""

    name: str
    role: Role
    ids: tuple[str, ...]

    def __post_init__(self) -> None:
        if not _NAME.fullmatch(self.name) or self.name == SERVER_USER:
            raise ValueError(f"identity name {self.name!r} must be 1-64 of A-Z a-z 0-9 _ . - "
                             f"and not {SERVER_USER!r}")
        if self.role not in ROLES:
            raise ValueError(f"identity {self.name!r}: role must be one of {ROLES}, "
                             f"got {self.role!r}")
        object.__setattr__(self, "ids", tuple(self.ids))
        if not self.ids:
            raise ValueError(f"identity {self.name!r}: needs at least one id")
        for ident in self.ids:
            wire.validate_id(ident, f"identity {self.name!r} id")

    @property
    def kind(self) -> str:
        return "camera" if self.role == "camera" else "robot"

    @property
    def is_cop(self) -> bool:
        return self.role in ("cop", "ros2-adapter")

    @classmethod
    def parse(cls, text: str) -> Identity:
        """``NAME:ROLE[:ID,ID...]`` (ids default to the name), e.g. ``cop1:cop``,
        ``cameras:camera:study-camera,kitchen-camera``."""
        parts = text.split(":")
        if len(parts) not in (2, 3):
            raise ValueError(f"identity {text!r}: expected NAME:ROLE or NAME:ROLE:ID,ID")
        ids = tuple(p for p in parts[2].split(",") if p) if len(parts) == 3 else (parts[0],)
        return cls(parts[0], parts[1], ids)  # type: ignore[arg-type]


def _rule(rid: str, messages: list[str], flow: str, keys: Iterable[str]) -> dict[str, Any]:
    return {"id": rid, "messages": messages, "flows": [flow], "permission": "allow",
            "key_exprs": sorted(set(keys))}


def _subjects(name: str) -> list[dict[str, Any]]:
    return [{"id": f"{name}-user", "usernames": [name]},
            {"id": f"{name}-cert", "cert_common_names": [name]}]


def _ros2_rules(name: str, namespaces: Iterable[str], bridge: bool) -> list[dict[str, Any]]:
    """The ROS 2 side of one robot: the bridge puts what the robot sends and subscribes to
    what it is sent; the adapter the other way round. Each must also hear the other's
    subscriptions (egress), as with the server's."""
    ns = list(namespaces)
    sends = [f"{n}/{t}" for n in ns for t in ROS2_FROM_ROBOT]
    sent = [f"{n}/{t}" for n in ns for t in ROS2_TO_ROBOT]
    put, sub = (sends, sent) if bridge else (sent, sends)
    return [
        _rule(f"{name}-ros2-publish", ["put"], "ingress", put),
        _rule(f"{name}-ros2-subscribe", ["declare_subscriber"], "ingress", sub),
        _rule(f"{name}-ros2-receive", ["put"], "egress", sub),
        _rule(f"{name}-ros2-hear-subscribers", ["declare_subscriber"], "egress",
              [f"{n}/**" for n in ns]),
    ]


def access_control(site: str, identities: Iterable[Identity],
                   server_user: str = SERVER_USER) -> dict[str, Any]:
    """The ``access_control`` section for ``site``: each identity publishes only its own keys
    and holds only its own liveliness tokens; a cop reads only its own waypoints; only
    ``server_user`` publishes waypoints and reads odometry, detections, frames and truth."""
    wire.validate_id(site, "site")
    if not _NAME.fullmatch(server_user):
        raise ValueError(f"server user {server_user!r} must be 1-64 of A-Z a-z 0-9 _ . -")
    idents = list(identities)
    names = [i.name for i in idents]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"identity names must be unique, repeated: {', '.join(dup)}")
    everything = [f"{wire.PREFIX}/{site}/**"]
    rules: list[dict[str, Any]] = []
    subjects: list[dict[str, Any]] = []
    policies: list[dict[str, Any]] = []

    def add(user: str, theirs: list[dict[str, Any]]) -> None:
        """``user``'s rules, subjects and the policy joining them."""
        mine = _subjects(user)
        rules.extend(theirs)
        subjects.extend(mine)
        policies.append({"id": f"{user}-policy", "rules": [r["id"] for r in theirs],
                         "subjects": [x["id"] for x in mine]})

    for ident in idents:
        n, kind = ident.name, ident.kind
        if ident.role == "ros2-bridge":
            add(n, _ros2_rules(n, ident.ids, bridge=True))
            continue
        own = [f"{wire.PREFIX}/{site}/{kind}/{i}" for i in ident.ids]
        mine = [
            _rule(f"{n}-publish", ["put"], "ingress",
                  (f"{k}/{t}" for k in own for t in PUBLISHES[ident.role])),
            _rule(f"{n}-alive", ["liveliness_token"], "ingress", (f"{k}/alive" for k in own)),
            # The server's subscriptions must reach a peer-mode agent, or it publishes nowhere.
            _rule(f"{n}-hear-subscribers", ["declare_subscriber",
                                            "declare_liveliness_subscriber"], "egress", everything),
        ]
        if ident.is_cop:
            waypoints = [f"{k}/waypoint" for k in own]
            mine += [_rule(f"{n}-subscribe-waypoints", ["declare_subscriber"], "ingress",
                           waypoints),
                     _rule(f"{n}-receive-waypoints", ["put"], "egress", waypoints)]
        if ident.role == "ros2-adapter":
            mine += _ros2_rules(n, ident.ids, bridge=False)
        add(n, mine)
    s = server_user
    add(s, [
        _rule(f"{s}-publish-waypoints", ["put"], "ingress",
              [f"{wire.PREFIX}/{site}/robot/*/waypoint"]),
        _rule(f"{s}-subscribe", ["declare_subscriber", "declare_liveliness_subscriber",
                                 "liveliness_query"], "ingress", everything),
        _rule(f"{s}-receive", ["put", "liveliness_token", "declare_subscriber", "reply"],
              "egress", everything),
    ])
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def router_config(site: str, identities: Iterable[Identity], *,
                  listen: Iterable[str] = ("tcp/0.0.0.0:7447",),
                  dictionary_file: str = "/etc/zenoh/credentials.txt") -> dict[str, Any]:
    """A whole ``zenohd`` configuration: router mode, no multicast scouting, user/password
    required (``dictionary_file``, lines ``user:password``), and :func:`access_control`."""
    return {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"dictionary_file": dictionary_file}}},
        "access_control": access_control(site, identities),
    }


def write_config(path: Path, config: Mapping[str, Any], comment: str = "") -> Path:
    """Write ``config`` as JSON (which is JSON5) with ``//`` comment lines on top."""
    head = "".join(f"// {line}\n" for line in comment.splitlines())
    path.write_text(head + json.dumps(config, indent=2) + "\n", encoding="utf-8")
    return path


def new_credentials(names: Iterable[str]) -> dict[str, str]:
    """A fresh random password for each user name."""
    out = {}
    for name in names:
        if not _NAME.fullmatch(name):
            raise ValueError(f"user name {name!r} must be 1-64 of A-Z a-z 0-9 _ . -")
        out[name] = secrets.token_urlsafe(24)
    return out


def write_private(path: Path, text: str) -> Path:
    """Write ``text`` readable by its owner only (created 0600, never world-readable)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(text)
    return path


def write_usrpwd_file(path: Path, credentials: Mapping[str, str]) -> Path:
    """The accepting side's ``transport/auth/usrpwd/dictionary_file``."""
    return write_private(path, "".join(f"{u}:{p}\n" for u, p in credentials.items()))


def write_env_file(path: Path, variables: Mapping[str, str]) -> Path:
    """``KEY=value`` lines (``docker compose --env-file``, ``env $(cat FILE)``), owner-only."""
    return write_private(path, "".join(f"{k}={v}\n" for k, v in variables.items()))


def password_variable(user: str) -> str:
    """The variable holding ``user``'s password in a compose env file:
    ``CNR_ZENOH_PASSWORD_<USER>``, upper case, ``-`` and ``.`` as ``_``."""
    return "CNR_ZENOH_PASSWORD_" + user.upper().replace("-", "_").replace(".", "_")
