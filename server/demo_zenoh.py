"""``cnr demo``'s per-run Zenoh credentials and access control.

Each run makes a private temporary folder (0700) with a random password per agent identity,
the server's ``usrpwd`` dictionary and the ACL file (``robot_agent/zenoh_acl.py``), plus an
env file for one spare robot that a user may start by hand. Agents get their credentials in
their environment, never on a command line (``ps`` shows those) or in a log. Stale agents of
an earlier run hold other passwords, so they cannot join this one.
"""

from __future__ import annotations

import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

from maps import bundled_map_path
from maps.loader import load_map
from maps.model import Map
from robot_agent import wire
from robot_agent.zenoh_acl import (
    Identity,
    new_credentials,
    router_config,
    write_config,
    write_env_file,
    write_usrpwd_file,
)

USER_ENV, PASSWORD_ENV = "CNR_ZENOH_USER", "CNR_ZENOH_PASSWORD"


@dataclass(frozen=True)
class DemoZenoh:
    folder: Path
    credentials: dict[str, str]
    usrpwd_file: Path
    acl_file: Path
    spare_robot: str

    def env(self, name: str) -> dict[str, str]:
        """The variables ``cnr robot``/``cnr camera`` read their credentials from."""
        return {USER_ENV: name, PASSWORD_ENV: self.credentials[name]}

    @property
    def spare_env_file(self) -> Path:
        return self.folder / f"{self.spare_robot}.env"

    def close(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)


def demo_identities(site: str, cop: str, world: Map | None = None) -> list[Identity]:
    """The demo's cop, robber, all of the map's cameras (map A's by default) and one spare
    cop."""
    world = world or load_map(bundled_map_path("mapA"))
    spare = "cop2" if cop != "cop2" else "cop3"
    return [Identity(cop, "cop", (cop,)), Identity("robber1", "robber", ("robber1",)),
            Identity("cameras", "camera", tuple(wire.camera_id_for(c.name)
                                                for c in world.cameras)),
            Identity(spare, "cop", (spare,))]


def make_demo_zenoh(site: str, cop: str, world: Map | None = None) -> DemoZenoh:
    identities = demo_identities(site, cop, world)
    folder = Path(tempfile.mkdtemp(prefix="cnr-demo-"))  # 0700: the owner's alone
    creds = new_credentials(i.name for i in identities)
    usrpwd = write_usrpwd_file(folder / "credentials.txt", creds)
    acl = write_config(folder / "acl.json5", router_config(site, identities),
                       "cnr demo: this run's Zenoh access control")
    spare = identities[-1].name
    demo = DemoZenoh(folder, creds, usrpwd, acl, spare)
    write_env_file(demo.spare_env_file, demo.env(spare))
    return demo
