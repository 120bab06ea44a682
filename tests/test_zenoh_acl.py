"""Zenoh access control (robot_agent/zenoh_acl.py), enforced by a real router session on
loopback: each identity publishes only its own keys, only the server publishes waypoints and
reads odometry, frames and truth, and anonymous peers get nothing (server/zenoh_spoof.py)."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from test_server_support import free_port, wait_for

from robot_agent import wire
from robot_agent.zenoh_acl import (
    Identity,
    access_control,
    new_credentials,
    router_config,
    write_usrpwd_file,
)
from robot_agent.zenoh_config import ZenohSettings
from server.zenoh_spoof import CHANNELS, spoof_attack

SITE = "lab"
IDENTITIES = [Identity("cop1", "cop", ("cop1",)), Identity("cop2", "cop", ("cop2",)),
              Identity("robber1", "robber", ("robber1",)),
              Identity("cameras", "camera", ("study-camera", "kitchen-camera"))]


class Deployment:
    """The embedded deployment: the server's session is the router robots connect to."""

    def __init__(self, tmp: Path, acl: bool = True) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.creds = new_credentials([i.name for i in IDENTITIES])
        self.creds["cop1-wrong"] = "not-the-password"
        extra = {}
        if acl:
            extra = {"usrpwd_dictionary_file": write_usrpwd_file(
                tmp / "users.txt", {k: v for k, v in self.creds.items() if "wrong" not in k}),
                "access_control": access_control(SITE, IDENTITIES)}
        self.server = ZenohSettings(mode="router", listen=(self.endpoint,), **extra).open()  # type: ignore[arg-type]

    def client(self, name: str | None) -> ZenohSettings:
        user = None if name is None else name.removesuffix("-wrong")
        return ZenohSettings(mode="client", connect=(self.endpoint,), username=user,
                             password=None if name is None else self.creds[name])


@pytest.fixture
def dep(tmp_path: Path) -> Iterator[Deployment]:
    d = Deployment(tmp_path)
    yield d
    d.server.close()


class Inbox:
    def __init__(self) -> None:
        self.keys: list[str] = []
        self.lock = threading.Lock()

    def __call__(self, sample: zenoh.Sample) -> None:
        with self.lock:
            kind = "PUT" if sample.kind == zenoh.SampleKind.PUT else "DELETE"
            self.keys.append(f"{kind}:{sample.key_expr}")

    def has(self, key: str) -> bool:
        with self.lock:
            return any(k.endswith(":" + key) for k in self.keys)

    def snapshot(self) -> list[str]:
        with self.lock:
            return list(self.keys)


def test_each_identity_reaches_the_server_on_its_own_keys_only(dep: Deployment) -> None:
    at_server, alive = Inbox(), Inbox()
    dep.server.declare_subscriber(f"cnr/{SITE}/**", at_server)
    dep.server.liveliness().declare_subscriber(wire.liveliness_sub(SITE), alive, history=True)
    published = {"cop1": [wire.odom_key(SITE, "cop1"), wire.detection_key(SITE, "cop1"),
                          wire.robot_frame_key(SITE, "cop1")],
                 "robber1": [wire.truth_key(SITE, "robber1")],
                 "cameras": [wire.camera_frame_key(SITE, "study-camera")]}
    sessions = {n: dep.client(n).open() for n in ("cop1", "cop2", "robber1", "cameras")}
    try:
        cop1_wp, cop2_wp, cop2_all = Inbox(), Inbox(), Inbox()
        sessions["cop1"].declare_subscriber(wire.waypoint_key(SITE, "cop1"), cop1_wp)
        sessions["cop2"].declare_subscriber(wire.waypoint_key(SITE, "cop2"), cop2_wp)
        sessions["cop2"].declare_subscriber("cnr/**", cop2_all)  # reads nothing of others'
        sessions["cop1"].liveliness().declare_token(wire.liveliness_key(SITE, "robot", "cop1"))
        sessions["cameras"].liveliness().declare_token(
            wire.liveliness_key(SITE, "camera", "study-camera"))

        def delivered() -> bool:
            for name, keys in published.items():
                for key in keys:
                    sessions[name].put(key, b"{}")
            # Off-identity publications, which must never arrive:
            sessions["cop1"].put(wire.odom_key(SITE, "cop2"), b"{}")
            sessions["cop1"].put(wire.truth_key(SITE, "cop1"), b"{}")
            sessions["cameras"].put(wire.camera_frame_key(SITE, "hallway-camera"), b"{}")
            sessions["cop1"].put(wire.waypoint_key(SITE, "cop2"), b"{}")
            dep.server.put(wire.waypoint_key(SITE, "cop1"), b"{}")
            dep.server.put(wire.waypoint_key(SITE, "cop2"), b"{}")
            return (all(at_server.has(k) for ks in published.values() for k in ks)
                    and cop1_wp.has(wire.waypoint_key(SITE, "cop1"))
                    and cop2_wp.has(wire.waypoint_key(SITE, "cop2")))

        wait_for(delivered, what="every identity's own messages", poll_s=0.1)
        wait_for(lambda: alive.has(wire.liveliness_key(SITE, "robot", "cop1"))
                 and alive.has(wire.liveliness_key(SITE, "camera", "study-camera")),
                 what="the cop's and camera's liveliness tokens")
        for key in (wire.odom_key(SITE, "cop2"), wire.truth_key(SITE, "cop1"),
                    wire.camera_frame_key(SITE, "hallway-camera")):
            assert not at_server.has(key), at_server.snapshot()
        # cop2 got its own waypoints and nothing else: not cop1's, nor anyone's odometry.
        assert set(cop2_all.snapshot()) == {f"PUT:{wire.waypoint_key(SITE, 'cop2')}"}
        assert set(cop2_wp.snapshot()) == {f"PUT:{wire.waypoint_key(SITE, 'cop2')}"}
    finally:
        for s in sessions.values():
            s.close()


def test_anonymous_and_wrong_password_cannot_even_connect(dep: Deployment) -> None:
    for who in (None, "cop1-wrong"):
        with pytest.raises(zenoh.ZError):
            dep.client(who).open()


@pytest.mark.parametrize("attacker", [None, "cop1-wrong", "cop2", "robber1", "cameras"])
def test_spoofs_from_any_other_identity_are_all_refused(dep: Deployment,
                                                        attacker: str | None) -> None:
    # A camera the cameras identity does not run: it may not speak for that one either.
    with dep.client("cop1").open() as robot:
        result = spoof_attack(dep.client(attacker), SITE, "cop1", server=dep.server,
                              robot=robot, camera_id="hallway-camera", settle_s=0.5)
    assert result.legit_delivered == {"odom": 5, "waypoint": 5}
    assert result.spoof_accepted == 0, result.as_dict()
    assert result.read == 0, result.as_dict()
    assert result.connected == (attacker in ("cop2", "robber1", "cameras"))


def test_a_cop_cannot_send_itself_waypoints_or_forge_truth(dep: Deployment) -> None:
    # cop1's own credentials: its odometry, detection and frame are its to send; nothing else.
    with dep.client("cop1").open() as robot:
        result = spoof_attack(dep.client("cop1"), SITE, "cop1", server=dep.server,
                              robot=robot, settle_s=0.5)
    assert {c: result.accepted[c] for c in ("waypoint", "truth", "camera_frame")} == {
        "waypoint": 0, "truth": 0, "camera_frame": 0}, result.as_dict()
    assert result.accepted["odom"] == 5 and result.accepted["alive"] == 1


def test_without_access_control_every_spoof_gets_through(tmp_path: Path) -> None:
    # The same attack on an open deployment: proves the counts above can be other than 0.
    dep = Deployment(tmp_path, acl=False)
    try:
        with dep.client(None).open() as robot:
            result = spoof_attack(dep.client(None), SITE, "cop1", server=dep.server,
                                  robot=robot, settle_s=0.2)
    finally:
        dep.server.close()
    assert result.connected
    assert all(result.accepted[c] > 0 for c in CHANNELS), result.as_dict()
    assert result.read > 0


def test_router_config_is_a_zenohd_config_and_rejects_bad_identities(tmp_path: Path) -> None:
    conf = router_config(SITE, IDENTITIES)
    assert conf["mode"] == "router" and conf["access_control"]["default_permission"] == "deny"
    with pytest.raises(ValueError, match="role"):
        Identity("x", "boss", ("x",))  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="'a:b'"):
        Identity("a:b", "cop", ("a",))
    with pytest.raises(ValueError, match="forbidden"):
        Identity("cop9", "cop", ("cop/9",))
    with pytest.raises(ValueError, match=r"unique.*cop1"):
        access_control(SITE, [IDENTITIES[0], IDENTITIES[0]])
    assert Identity.parse("cameras:camera:a,b") == Identity("cameras", "camera", ("a", "b"))
    with pytest.raises(ValueError, match="NAME:ROLE"):
        Identity.parse("cop1")
