"""Server settings from the environment (prefix ``CNR_``) or an env file, via pydantic-settings.

Lists (tokens, endpoints) are comma-separated strings in the environment:
``CNR_OPERATOR_TOKENS=abc,def``. Nothing here opens anything: :func:`server.app.create_app`
does that in its lifespan.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

from pydantic import Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from robot_agent.zenoh_config import ZenohSettings

REPO_ROOT = Path(__file__).resolve().parents[1]
#: Policy loop rates a session may ask for [Hz]: below, a step every 100 s is no search;
#: above, a step cannot finish within its period (and 1/rate must stay a usable timeout).
RATE_HZ_MIN, RATE_HZ_MAX = 0.01, 50.0


def split_csv(text: str) -> tuple[str, ...]:
    """``"a, b,,c"`` -> ``("a", "b", "c")``."""
    return tuple(p.strip() for p in text.split(",") if p.strip())


class Settings(BaseSettings):
    """Everything ``cnr serve`` / ``cnr demo`` can be told; see the field descriptions."""

    model_config = SettingsConfigDict(env_prefix="CNR_", env_file=None, extra="ignore")

    host: str = "127.0.0.1"
    port: int = Field(default=8000, ge=0, le=65535)
    data_dir: Path = Path("cnr-data")
    db_path: Path | None = Field(default=None,
                                 description="SQLite file (default data_dir/cnr.sqlite)")
    operator_tokens: str = Field(default="", description="comma-separated bearer tokens")
    experimenter_tokens: str = Field(default="", description="comma-separated bearer tokens")
    site: str = "lab"
    default_robot_id: str = "cop1"
    zenoh_mode: Literal["peer", "client", "router"] = "peer"
    zenoh_listen: str = Field(default="tcp/127.0.0.1:7447",
                              description="comma-separated endpoints")
    zenoh_connect: str = Field(default="", description="comma-separated endpoints (a router)")
    zenoh_user: str | None = None
    zenoh_password: str | None = Field(default=None, repr=False)
    zenoh_usrpwd_file: Path | None = None
    zenoh_tls_root_ca: Path | None = None
    zenoh_tls_cert: Path | None = None
    zenoh_tls_key: Path | None = None
    zenoh_acl_file: Path | None = Field(
        default=None, description="Zenoh JSON5 config file whose access_control section the "
        "server's session enforces (e.g. the router's, written by `cnr zenoh-acl`)")
    policy_rate_hz: float = Field(default=2.0, ge=RATE_HZ_MIN, le=RATE_HZ_MAX)
    odom_stale_s: float = Field(
        default=1.0, gt=0.0, le=60.0,
        description="a running session's cop whose last odometry is older than this pauses "
        "the session (no viewcone is fused from a frozen pose) until odometry is fresh again")
    robot_max_speed_mps: float = Field(
        default=2.0, gt=0.0, le=100.0,
        description="odometry implying a faster move than this (plus 0.5 m) is refused")
    question_refresh_s: float = Field(default=15.0, gt=0.0)
    robot_grace_s: float = Field(
        default=10.0, gt=0.0,
        description="after a restart, a running session's cop that is not back within this "
        "many seconds is marked lost (the session pauses until it returns)")
    max_body_bytes: int = Field(default=64 * 1024, ge=1024)
    checkpoint_steps: int = Field(
        default=200, ge=1, le=100_000,
        description="policy steps between belief checkpoints: a restart replays at most this many")
    maps_dir: Path | None = Field(
        default=None, description="folder of the site's own map files, loaded beside the "
        "bundled ones; uploads go there (default data_dir/maps)")
    solve_args: str = Field(
        default="", description="extra `cnr solve` options of background solves, e.g. "
        "'--beliefs 40' (default: cnr solve's settings)")
    http_read_timeout_s: float = Field(
        default=20.0, gt=0.0, le=300.0,
        description="a request's headers and body must arrive within this many seconds of "
        "the connection opening (or of the previous response); else it is closed (408)")
    http_max_connections: int = Field(
        default=1000, ge=1, le=100_000,
        description="open HTTP and WebSocket connections; past it the oldest connection still "
        "sending its request is closed, or the new one gets an immediate 503")
    max_agents: int = Field(default=256, ge=1, le=100_000,
                            description="robots and cameras tracked per site")
    max_frame_bytes: int = Field(default=2 * 1024 * 1024, ge=1024,
                                 description="largest Zenoh sample (camera frame) accepted")
    policy_dir: Path | None = Field(default=None,
                                  description="folder holding policies/<map>.policy.json.gz "
                                  "(default data_dir)")
    web_dir: Path = REPO_ROOT / "web"
    viser_enabled: bool = Field(
        default=True, description="serve the 3-D scenes at /viser/ (operators) and /viser-exp/ "
        "(experimenters, with the robber's true pose), for `cnr serve` and `cnr demo` alike")
    viser_map: str = Field(default="mapA", description="the map the 3-D scenes show")
    # viser has no authentication: it must stay on loopback, reached through the proxy only.
    viser_host: str = "127.0.0.1"
    viser_port: int = Field(default=0, ge=0, le=65535,
                            description="operator scene's loopback port (0: any free one)")
    viser_exp_port: int = Field(default=0, ge=0, le=65535,
                                description="experimenter scene's loopback port (0: any free one)")

    @field_validator("policy_rate_hz", "question_refresh_s", "robot_grace_s", "odom_stale_s",
                     "robot_max_speed_mps", "http_read_timeout_s")
    @classmethod
    def _finite(cls, v: float) -> float:
        if not math.isfinite(v):
            raise ValueError(f"must be finite, got {v!r}")
        return v

    @property
    def maps_folder(self) -> Path:
        return self.maps_dir if self.maps_dir is not None else self.data_dir / "maps"

    @property
    def database_path(self) -> Path:
        return self.db_path if self.db_path is not None else self.data_dir / "cnr.sqlite"

    def tokens(self) -> dict[str, str]:
        """token -> role; an experimenter token listed as both counts as experimenter."""
        out = {t: "operator" for t in split_csv(self.operator_tokens)}
        out.update({t: "experimenter" for t in split_csv(self.experimenter_tokens)})
        return out

    def zenoh(self) -> ZenohSettings:
        """The server's Zenoh session settings (ValueError names a bad endpoint)."""
        return ZenohSettings(
            mode=self.zenoh_mode,
            listen=split_csv(self.zenoh_listen),
            connect=split_csv(self.zenoh_connect),
            username=self.zenoh_user,
            password=self.zenoh_password,
            usrpwd_dictionary_file=self.zenoh_usrpwd_file,
            tls_root_ca=self.zenoh_tls_root_ca,
            tls_cert=self.zenoh_tls_cert,
            tls_key=self.zenoh_tls_key,
            acl_file=self.zenoh_acl_file,
        )
