"""Mutual TLS with a CA the test makes (trustme): a robot's certificate common name is its
identity in the access control, a certificate from another CA cannot connect at all."""

from __future__ import annotations

from pathlib import Path

import pytest
import trustme
import zenoh
from test_server_support import free_port

from robot_agent.zenoh_acl import Identity, access_control
from robot_agent.zenoh_config import ZenohSettings
from server.zenoh_spoof import spoof_attack

IDENTITIES = [Identity("cop1", "cop", ("cop1",)), Identity("cop2", "cop", ("cop2",))]


def _pem(tmp: Path, name: str, ca: trustme.CA, common_name: str) -> tuple[Path, Path]:
    cert = ca.issue_cert("localhost", common_name=common_name)
    cert.cert_chain_pems[0].write_to_path(tmp / f"{name}.pem")
    cert.private_key_pem.write_to_path(tmp / f"{name}.key")
    return tmp / f"{name}.pem", tmp / f"{name}.key"


def test_mtls_common_names_are_identities(tmp_path: Path) -> None:
    ca, rogue_ca = trustme.CA(), trustme.CA()
    ca.cert_pem.write_to_path(tmp_path / "ca.pem")
    port = free_port()
    cert, key = _pem(tmp_path, "router", ca, "router")
    # No usrpwd here: the certificate alone authenticates.
    router = ZenohSettings(mode="router", listen=(f"tls/localhost:{port}",),
                           tls_root_ca=tmp_path / "ca.pem", tls_cert=cert, tls_key=key,
                           tls_mtls=True, access_control=access_control("lab", IDENTITIES))

    def client(name: str, issuer: trustme.CA) -> ZenohSettings:
        c, k = _pem(tmp_path, name, issuer, name)
        return ZenohSettings(mode="client", connect=(f"tls/localhost:{port}",),
                             tls_root_ca=tmp_path / "ca.pem", tls_cert=c, tls_key=k,
                             tls_mtls=True)

    with router.open() as server:
        with client("cop1", ca).open() as robot:
            result = spoof_attack(client("cop2", ca), "lab", "cop1", server=server,
                                  robot=robot, settle_s=0.5)
            assert result.legit_delivered == {"odom": 5, "waypoint": 5}
            assert result.connected and result.spoof_accepted == 0, result.as_dict()
            # The same attack with cop1's own certificate: its odometry is its to send.
            own = spoof_attack(client("cop1", ca), "lab", "cop1", server=server, robot=robot,
                               settle_s=0.5)
            assert own.accepted["odom"] == 5 and own.accepted["waypoint"] == 0
        with pytest.raises(zenoh.ZError):
            client("cop1", rogue_ca).open()
