"""``cnr zenoh-acl``: the Zenoh router configuration with the site's access control.

The same file serves ``zenohd -c FILE`` (docker-compose mounts ``deploy/zenohd.json5``) and
``cnr serve`` (``CNR_ZENOH_ACL_FILE``, which takes its ``access_control`` section).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

#: docker-compose's agents: the cop, the robber and map A's six cameras in one process, and
#: the ROS 2 robot cop2 (its zenoh-bridge-ros2dds for namespace /cop2 and its cnr ros2).
COMPOSE_IDENTITIES = (
    "cop1:cop", "robber1:robber",
    "cameras:camera:study-camera,hallway-camera,library-camera,billiard-room-camera,"
    "dining-room-camera,kitchen-camera",
    "cop2:ros2-adapter", "ros2bridge:ros2-bridge:cop2",
)
COMPOSE_FILE_NOTE = (
    "Written by `cnr zenoh-acl` (robot_agent/zenoh_acl.py); regenerate, do not edit.\n"
    "zenohd -c this-file. Passwords: the dictionary_file below, lines user:password\n"
    "(`cnr zenoh-acl --credentials DIR` makes one with random passwords).")


def zenoh_acl(
    out: Annotated[Path, typer.Option(help="The router config file to write (JSON5).")],
    site: Annotated[str, typer.Option(help="Site name: the second chunk of every key.")] = "lab",
    identity: Annotated[list[str] | None, typer.Option(
        "--identity", help="NAME:ROLE[:ID,ID...] (role cop, robber, camera, ros2-adapter "
        "(a cop for a ROS 2 robot) or ros2-bridge (ids: its namespaces); ids default to "
        "NAME); default: docker-compose's cop1, robber1, map A's cameras, the ROS 2 cop2 "
        "and its bridge.")] = None,
    listen: Annotated[str, typer.Option(help="The router's listen endpoint.")]
    = "tcp/0.0.0.0:7447",
    dictionary_file: Annotated[str, typer.Option(
        help="Where the router reads user:password lines.")] = "/etc/zenoh/credentials.txt",
    credentials: Annotated[Path | None, typer.Option(
        help="Also write DIR/credentials.txt (random passwords, the server's too) and "
        "DIR/passwords.env (CNR_ZENOH_PASSWORD_<NAME>=..., for docker compose --env-file).")]
    = None,
) -> None:
    """Write a zenohd config: router mode, user/password required, the site's ACL."""
    from robot_agent.zenoh_acl import (
        SERVER_USER,
        Identity,
        new_credentials,
        password_variable,
        router_config,
        write_config,
        write_env_file,
        write_usrpwd_file,
    )

    try:
        idents = [Identity.parse(t) for t in (identity or COMPOSE_IDENTITIES)]
        config = router_config(site, idents, listen=(listen,), dictionary_file=dictionary_file)
    except ValueError as err:
        raise typer.BadParameter(str(err)) from None
    typer.echo(str(write_config(out, config, COMPOSE_FILE_NOTE)))
    if credentials is not None:
        credentials.mkdir(parents=True, exist_ok=True, mode=0o700)
        creds = new_credentials([SERVER_USER, *(i.name for i in idents)])
        typer.echo(str(write_usrpwd_file(credentials / "credentials.txt", creds)))
        env = {password_variable(n): p for n, p in creds.items()}
        typer.echo(str(write_env_file(credentials / "passwords.env", env)))


def register(app: typer.Typer) -> None:
    app.command("zenoh-acl")(zenoh_acl)
