"""``cnr ros2``: run the ROS 2 adapter (``robot_agent/ros2_adapter.py``) until Ctrl-C.

One robot from the flags, or several from ``--config robots.yaml``
(``robot_agent/ros2_config.py``), all on one Zenoh session opened with the same flags as
``cnr robot`` (mode, endpoints, user/password, TLS). ``cnr/cli.py`` calls :func:`register`.
Heavy modules (zenoh, rosbags, numpy) are imported when the command runs, not to print help.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import asdict
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from robot_agent.cli import (
    CaOpt,
    CertOpt,
    ConnectOpt,
    KeyOpt,
    ListenOpt,
    PassOpt,
    SiteOpt,
    UserOpt,
    ZMode,
    ZModeOpt,
    _run_until_interrupted,
    _settings,
    log_to_stderr,
)
from robot_agent.ros2_topics import Topics

if TYPE_CHECKING:
    from robot_agent.ros2_adapter import Ros2Adapter
    from robot_agent.ros2_config import AdaptersConfig

#: The topics' default names (``robot_agent/ros2_topics.py``, which imports no zenoh).
TOPIC_DEFAULTS = asdict(Topics())


def _topic_opt(name: str, what: str) -> object:
    return typer.Option(f"--{name}-topic", help=f"{what} (default {TOPIC_DEFAULTS[name]}).")


def _parse_transform(text: str) -> tuple[float, float, float]:
    parts = text.split(",")
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != 3:
        raise typer.BadParameter(f"--odom-to-map {text!r}: expected X,Y,YAW (metres, radians)")
    return values


def ros2(
    robot_id: Annotated[str | None, typer.Option(
        "--id", help="cnr robot id (default cop1).")] = None,
    namespace: Annotated[str | None, typer.Option(
        help="ROS namespace of the robot's topics (default /<id>).")] = None,
    config: Annotated[Path | None, typer.Option(
        "--config", help="YAML file listing several robots (instead of --id and the "
        "per-robot flags).")] = None,
    site: SiteOpt = "lab",
    odom_topic: Annotated[str | None, _topic_opt("odom", "nav_msgs/Odometry in")] = None,
    goal_topic: Annotated[str | None, _topic_opt("goal", "geometry_msgs/PoseStamped out")] = None,
    path_topic: Annotated[str | None, _topic_opt("path", "nav_msgs/Path out")] = None,
    image_topic: Annotated[str | None, _topic_opt(
        "image", "sensor_msgs/CompressedImage (JPEG) in")] = None,
    detection_topic: Annotated[str | None, _topic_opt(
        "detection", "geometry_msgs/PointStamped in")] = None,
    map_frame: Annotated[str, typer.Option(help="Frame id of poses in cnr's map.")] = "map",
    odom_frame: Annotated[str, typer.Option(
        help="Frame id of poses that go through --odom-to-map.")] = "odom",
    goal_frame: Annotated[str, typer.Option(
        help="Frame of the goals and paths sent (the map frame or the odom frame).")] = "map",
    odom_to_map: Annotated[str, typer.Option(
        help="X,Y,YAW: the odom frame's pose in the map (metres, metres, radians).")] = "0,0,0",
    confidence: Annotated[float, typer.Option(
        min=0.0, max=1.0, help="Confidence given to each detection.")] = 1.0,
    frame_hz: Annotated[float, typer.Option(
        min=0.0, help="Camera frames forwarded per second at most (0: all).")] = 2.0,
    connect: ConnectOpt = None,
    listen: ListenOpt = None,
    zenoh_mode: ZModeOpt = ZMode.peer,
    user: UserOpt = None,
    password: PassOpt = None,
    tls_root_ca: CaOpt = None,
    tls_cert: CertOpt = None,
    tls_key: KeyOpt = None,
) -> None:
    """Join ROS 2 robots (Nav2, behind zenoh-bridge-ros2dds) to cnr, without code of theirs."""
    from robot_agent.ros2_adapter import Ros2Adapter
    from robot_agent.ros2_config import AdaptersConfig, RobotConfig, TopicsConfig, load_config

    log_to_stderr()
    cfg: AdaptersConfig
    if config is not None:
        given = [f for f, v in (("--id", robot_id), ("--namespace", namespace),
                                ("--odom-topic", odom_topic), ("--goal-topic", goal_topic),
                                ("--path-topic", path_topic), ("--image-topic", image_topic),
                                ("--detection-topic", detection_topic)) if v is not None]
        if given:
            raise typer.BadParameter(f"--config sets every robot: drop {', '.join(given)}")
        try:
            cfg = load_config(config)
        except ValueError as err:
            raise typer.BadParameter(str(err)) from None
    else:
        topics = {k: v for k, v in (("odom", odom_topic), ("goal", goal_topic),
                                    ("path", path_topic), ("image", image_topic),
                                    ("detection", detection_topic)) if v is not None}
        try:
            robot = RobotConfig(
                id=robot_id or "cop1", namespace=namespace or "", topics=TopicsConfig(**topics),
                map_frame=map_frame, odom_frame=odom_frame, goal_frame=goal_frame,
                odom_to_map=_parse_transform(odom_to_map), confidence=confidence,
                frame_hz=frame_hz).check()
            cfg = AdaptersConfig(site=site, robots=[robot])
        except ValueError as err:  # pydantic's ValidationError is one
            raise typer.BadParameter(str(err)) from None
    settings = _settings(connect, listen, zenoh_mode, user, password, tls_root_ca, tls_cert,
                         tls_key)
    with settings.open() as session:
        adapters = [Ros2Adapter(session, cfg.site, r.id, r.ros_namespace(), r.ros_topics(),
                                r.frames(), r.confidence, r.frame_hz) for r in cfg.robots]
        for ad in adapters:
            typer.echo(f"ros2 {ad.id}: {ad.keys['odom']} -> cnr/{cfg.site}/robot/{ad.id}/odom,"
                       f" waypoints -> {ad.keys['goal']} and {ad.keys['path']} (Ctrl-C to stop)")
        _run_until_interrupted(_all(adapters), lambda: "\n".join(a.describe() for a in adapters))


@contextmanager
def _all(adapters: list[Ros2Adapter]) -> Iterator[None]:
    """Start several adapters as one, stop them in reverse order."""
    with ExitStack() as stack:
        for ad in adapters:
            stack.enter_context(ad)
        yield


def register(app: typer.Typer) -> None:
    app.command("ros2")(ros2)
