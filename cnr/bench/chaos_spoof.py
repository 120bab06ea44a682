"""The spoofing attack of ``cnr bench chaos``: a peer that is not the robot speaks for it.

The deployment is the embedded one (``cnr demo``, ``cnr serve`` with the ACL): the server's
Zenoh session is the router, with user/password and the access control list made from the
demo's identities. Each attacker (no credentials, a wrong password, another cop, the robber,
the cameras, for a camera no identity runs) runs :func:`server.zenoh_spoof.spoof_attack`;
``spoof_accepted`` sums what reached the server or the robot. The same attack on a router
without the ACL is the control: it must get through, or the count above proves nothing.
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Any

from server.local_run import free_port

SITE, VICTIM = "lab", "cop1"
#: Peers that are not the victim cop: no credentials, its name with a wrong password, and
#: every other identity of the deployment.
ATTACKERS = (None, "cop1-wrong", "cop2", "robber1", "cameras")


def spoof_figures(count: int = 5) -> dict[str, Any]:
    from robot_agent.zenoh_acl import access_control, new_credentials, write_usrpwd_file
    from robot_agent.zenoh_config import ZenohSettings
    from server.demo_zenoh import demo_identities
    from server.zenoh_spoof import spoof_attack

    identities = demo_identities(SITE, VICTIM)  # cop1, robber1, map A's cameras, cop2
    creds = new_credentials(i.name for i in identities)
    per: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        usrpwd = write_usrpwd_file(Path(tmp) / "users.txt", creds)

        def run(acl: bool, attacker: str | None) -> Any:
            endpoint = f"tcp/127.0.0.1:{free_port()}"
            extra: dict[str, Any] = {}
            if acl:
                extra = {"usrpwd_dictionary_file": usrpwd,
                         "access_control": access_control(SITE, identities)}
            user = None if attacker is None else attacker.removesuffix("-wrong")
            password = None if attacker is None else (
                "not-the-password" if attacker.endswith("-wrong") else creds[attacker])
            # Without authentication a client must offer none (the router refuses it).
            if not acl:
                user = password = None
            with ZenohSettings(mode="router", listen=(endpoint,), **extra).open() as server, \
                    ZenohSettings(mode="client", connect=(endpoint,),
                                  username=VICTIM if acl else None,
                                  password=creds[VICTIM] if acl else None).open() as robot:
                return spoof_attack(
                    ZenohSettings(mode="client", connect=(endpoint,), username=user,
                                  password=password),
                    SITE, VICTIM, server=server, robot=robot, camera_id="attic-camera",
                    count=count, settle_s=0.5, timeout_s=30.0)  # 10 s was short under load

        for attacker in ATTACKERS:
            per[attacker or "anonymous"] = run(True, attacker).as_dict()
        control = run(False, None)
    return {"spoof_accepted": sum(r["spoof_accepted"] for r in per.values()),
            "spoof_read": sum(r["read"] for r in per.values()),
            "spoof_accepted_without_acl": control.spoof_accepted, "attackers": per}
