"""deploy/zenohd.json5, the router config docker-compose's zenohd runs with: it is what
`cnr zenoh-acl` writes (one definition), and a Python session opened in router mode from it
enforces its access control on the compose deployment's shape (the server a client too)."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import pytest
import yaml
import zenoh
from test_server_support import free_port
from typer.testing import CliRunner

from cnr.cli import app
from robot_agent.zenoh_acl import new_credentials, write_usrpwd_file
from robot_agent.zenoh_config import ZenohSettings
from server.zenoh_spoof import spoof_attack

ROOT = Path(__file__).resolve().parents[1]
ROUTER_FILE = ROOT / "deploy" / "zenohd.json5"


def test_checked_in_file_is_what_cnr_zenoh_acl_writes(tmp_path: Path) -> None:
    out = tmp_path / "zenohd.json5"
    result = CliRunner().invoke(app, ["zenoh-acl", "--out", str(out),
                                      "--credentials", str(tmp_path / "secrets")])
    assert result.exit_code == 0, result.output
    assert out.read_text() == ROUTER_FILE.read_text()  # regenerate with `cnr zenoh-acl`
    users = dict(line.split(":", 1) for line in
                 (tmp_path / "secrets" / "credentials.txt").read_text().splitlines())
    assert set(users) == {"server", "cop1", "robber1", "cameras", "cop2", "ros2bridge"}
    env = (tmp_path / "secrets" / "passwords.env").read_text()
    assert f"CNR_ZENOH_PASSWORD_COP1={users['cop1']}\n" in env
    compose = yaml.safe_load((ROOT / "docker-compose.yml").read_text())["services"]
    volumes = compose["zenohd"]["volumes"]
    assert "./deploy/zenohd.json5:/etc/zenoh/router.json5:ro" in volumes
    conf = json.loads("\n".join(ln for ln in ROUTER_FILE.read_text().splitlines()
                                if not ln.startswith("//")))
    assert any(v.endswith(":" + conf["transport"]["auth"]["usrpwd"]["dictionary_file"] + ":ro")
               for v in volumes)
    # Every compose agent's user is an identity of the file, with a password variable.
    for svc in ("server", "cop", "robber", "cameras"):
        user = compose[svc]["environment"]["CNR_ZENOH_USER"]
        assert user in users
        assert f"CNR_ZENOH_PASSWORD_{user.upper()}" in compose[svc]["environment"][
            "CNR_ZENOH_PASSWORD"]


def test_bad_identity_is_named(tmp_path: Path) -> None:
    result = CliRunner().invoke(app, ["zenoh-acl", "--out", str(tmp_path / "x.json5"),
                                      "--identity", "cop1:pilot"])
    assert result.exit_code != 0 and "pilot" in result.output


class ComposeRouter:
    """zenohd's stand-in: a Python router session from the checked-in file."""

    def __init__(self, tmp: Path) -> None:
        self.endpoint = f"tcp/127.0.0.1:{free_port()}"
        self.creds = new_credentials(["server", "cop1", "robber1", "cameras"])
        conf = zenoh.Config.from_file(str(ROUTER_FILE))
        # Only what a container changes: where it listens and where the passwords are.
        conf.insert_json5("listen/endpoints", json.dumps([self.endpoint]))
        conf.insert_json5("transport/auth/usrpwd/dictionary_file",
                          json.dumps(str(write_usrpwd_file(tmp / "creds.txt", self.creds))))
        self.router = zenoh.open(conf)

    def client(self, user: str | None) -> ZenohSettings:
        return ZenohSettings(mode="client", connect=(self.endpoint,), username=user,
                             password=None if user is None else self.creds[user])


@pytest.fixture
def compose_router(tmp_path: Path) -> Iterator[ComposeRouter]:
    r = ComposeRouter(tmp_path)
    yield r
    r.router.close()


@pytest.mark.parametrize("attacker", [None, "robber1", "cameras"])
def test_router_from_the_file_refuses_spoofs(compose_router: ComposeRouter,
                                             attacker: str | None) -> None:
    r = compose_router
    camera = "unlisted-camera" if attacker == "cameras" else "hallway-camera"  # not its own
    with r.client("server").open() as server, r.client("cop1").open() as robot:
        result = spoof_attack(r.client(attacker), "lab", "cop1", server=server, robot=robot,
                              camera_id=camera, settle_s=0.5)
    # The server, itself a client here, got the cop's odometry and sent it waypoints...
    assert result.legit_delivered == {"odom": 5, "waypoint": 5}
    # ...and nothing of the attacker's, who read nothing.
    assert result.spoof_accepted == 0, result.as_dict()
    assert result.read == 0


def test_server_client_sees_the_cops_liveliness(compose_router: ComposeRouter) -> None:
    from test_server_support import wait_for

    r = compose_router
    seen: list[str] = []
    with r.client("server").open() as server:
        server.liveliness().declare_subscriber(
            "cnr/lab/*/*/alive", lambda s: seen.append(f"{s.kind}:{s.key_expr}"), history=True)
        with r.client("cop1").open() as cop:
            cop.liveliness().declare_token("cnr/lab/robot/cop1/alive")
            wait_for(lambda: any("PUT" in k for k in seen), what="the cop's token")
        wait_for(lambda: any("DELETE" in k for k in seen), what="the cop's token withdrawn")


def test_the_server_takes_the_files_access_control(tmp_path: Path) -> None:
    # CNR_ZENOH_ACL_FILE: `cnr serve` enforces the same section the router does.
    from server.settings import Settings

    conf = json.loads("\n".join(ln for ln in ROUTER_FILE.read_text().splitlines()
                                if not ln.startswith("//")))
    entries = Settings(zenoh_acl_file=ROUTER_FILE).zenoh().as_json5()
    acl = entries["access_control"]  # zenoh's parse: absent subject fields become null
    acl["subjects"] = [{k: v for k, v in x.items() if v is not None} for x in acl["subjects"]]
    assert {k: acl[k] for k in conf["access_control"]} == conf["access_control"]
    bad = tmp_path / "bad.json5"
    bad.write_text('{"access_control": {"enabled": true, "rules": [{"id": 1}]}}')
    with pytest.raises(ValueError, match=r"bad\.json5"):
        ZenohSettings(acl_file=bad).as_json5()
    empty = tmp_path / "empty.json5"
    empty.write_text("{}")
    with pytest.raises(ValueError, match="no enabled access_control"):
        ZenohSettings(acl_file=empty).as_json5()
