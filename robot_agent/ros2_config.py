"""Settings of ROS 2 adapters: one robot from command-line flags, or several from a YAML file.

The file (``cnr ros2 --config robots.yaml``) lists the robots; every key but ``id`` is
optional and defaults as the flags do::

    site: lab
    robots:
      - id: cop1
        namespace: /cop1              # default /<id>
        topics: {odom: odom, goal: goal_pose, path: cnr/path,
                 image: camera/image_raw/compressed, detection: cnr/detection}
        map_frame: map
        odom_frame: odom
        goal_frame: map               # or the odom frame, for robots not localised in our map
        odom_to_map: [0.0, 0.0, 0.0]  # x [m], y [m], yaw [rad] of the odom frame in the map
        confidence: 1.0               # given to every detection (a PointStamped has none)
        frame_hz: 2.0                 # camera frames forwarded per second at most

Zenoh settings (endpoints, user/password, TLS) are never in the file: they come from the same
flags and environment variables as every robot's.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import yaml
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError

from robot_agent import ros2_msgs as rm
from robot_agent import wire
from robot_agent.ros2_topics import Topics, bridge_key

Id = Annotated[str, AfterValidator(wire.validate_id)]
_TOPICS = Topics()


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class TopicsConfig(_Strict):
    odom: str = _TOPICS.odom
    goal: str = _TOPICS.goal
    path: str = _TOPICS.path
    image: str = _TOPICS.image
    detection: str = _TOPICS.detection


class RobotConfig(_Strict):
    id: Id
    namespace: str = ""
    topics: TopicsConfig = TopicsConfig()
    map_frame: str = "map"
    odom_frame: str = "odom"
    goal_frame: str = "map"
    odom_to_map: tuple[float, float, float] = (0.0, 0.0, 0.0)
    confidence: float = Field(default=rm.DEFAULT_CONFIDENCE, ge=0.0, le=1.0)
    frame_hz: float = Field(default=2.0, ge=0.0)

    def ros_namespace(self) -> str:
        return self.namespace or f"/{self.id}"

    def ros_topics(self) -> Topics:
        return Topics(**self.topics.model_dump())

    def frames(self) -> rm.Frames:
        return rm.Frames(map_frame=self.map_frame, odom_frame=self.odom_frame,
                         goal_frame=self.goal_frame,
                         odom_to_map=rm.StaticTransform(*self.odom_to_map))

    def check(self) -> RobotConfig:
        """Every derived value too (keys, frames), so a bad robot fails before any starts."""
        self.frames()
        for name, topic in self.topics.model_dump().items():
            try:
                bridge_key(self.ros_namespace(), topic)
            except ValueError as err:
                raise ValueError(f"topics.{name}: {err}") from None
        return self


class AdaptersConfig(_Strict):
    site: Id = "lab"
    robots: list[RobotConfig] = Field(min_length=1)


def _first_error(err: ValidationError) -> str:
    first = err.errors()[0]
    where = ".".join(str(p) for p in first["loc"]) or "<file>"
    return f"{where}: {first['msg']} (got {first.get('input')!r})"


def load_config(path: Path) -> AdaptersConfig:
    """The adapters of ``path``; ``ValueError`` naming the file, the field and the value."""
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
        cfg = AdaptersConfig.model_validate(data)
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as err:
        raise ValueError(f"{path}: cannot read: {err}") from None
    except ValidationError as err:
        raise ValueError(f"{path}: {_first_error(err)}") from None
    ids = [r.id for r in cfg.robots]
    dup = sorted({i for i in ids if ids.count(i) > 1})
    if dup:
        raise ValueError(f"{path}: robots: id(s) {dup} appear more than once")
    for i, robot in enumerate(cfg.robots):
        try:
            robot.check()
        except ValueError as err:
            raise ValueError(f"{path}: robots.{i} ({robot.id}): {err}") from None
    return cfg
