"""The service's settings: what ``flightsvc run`` configures (TOML + flags, :mod:`flightsvc.config`)."""

from __future__ import annotations

from dataclasses import dataclass, field

from flightsvc.video import VideoConfig
from mav_bridge import GimbalConfig, GimbalFlavour

__all__ = ["DEFAULT_TRACKER", "LIVE_HISTORY_FRAMES", "ComponentConfig"]

DEFAULT_TRACKER = "fusion"
"""The tracker of ``run``, ``replay``, ``eval`` and the config file when none is named."""

LIVE_HISTORY_FRAMES = 900
"""Frame records a live ``flightsvc run`` keeps (the health message reads the last 40): a flight
of hours must not hold a record of every frame."""


@dataclass(frozen=True, slots=True)
class ComponentConfig:
    """What ``flightsvc run`` configures; defaults work against the mock autopilot."""

    mavlink_url: str | None = "udpout://127.0.0.1:14550"
    """``None``: no MAVLink link at all (an offline replay)."""
    flavour: GimbalFlavour | None = None       # None: from the autopilot's heartbeat
    component_id: int = 100
    system_id: int | None = None               # None: learned from the autopilot's heartbeat
    tracker: str = DEFAULT_TRACKER
    """The project's best measured tracker (``fusion``); ``csrt`` and ``kcf`` are OpenCV baselines."""
    gimbal: GimbalConfig = field(default_factory=GimbalConfig)
    """Gimbal control: rate, PID gains, slew limit, gain schedule (defaults in :mod:`mav_bridge`);
    the ids, flavour and field of view are filled in from this config and the camera."""
    gimbal_status_interval_us: int = 20_000    # asked of the autopilot (50 Hz) for rendering/geo
    terrain_alt_amsl_m: float | None = None    # None: home altitude from GLOBAL_POSITION_INT
    tick_s: float = 0.01
    signing_key: bytes | None = field(default=None, repr=False)
    """MAVLink 2 signing key (32 bytes): sign everything we send, refuse unsigned/badly signed input."""
    allowed_system_ids: frozenset[int] | None = None
    """Only commands from these sysids are obeyed (``None``: any)."""
    follow_target_sysid: int | None = None
    """Send FOLLOW_TARGET from this second sysid (ArduPilot's FOLL_SYSID); ``None``: off."""
    landing_target: bool = False
    """Send LANDING_TARGET angles (precision landing on the tracked target); off by default."""
    release_after_lost_s: float = 3.0
    """Hand gimbal control back when the target has been lost this long."""
    gimbal_control: bool = True
    """Take and steer the gimbal while tracking (a replay turns it off: its video is recorded)."""
    history_frames: int = 36_000
    """:attr:`FlightService.records` keeps the last this many frames (30 min at 20 fps: the lab's
    runs and replays join them with the truth); a live ``flightsvc run`` keeps
    :data:`LIVE_HISTORY_FRAMES`."""
    health_interval_s: float = 1.0
    video: VideoConfig = field(default_factory=VideoConfig)
    """The video stream advertised to the ground station (and, ``serve``, sent to it): ``[video]``."""
    perception_threads: int | None = 1
    """Intra-op threads of the tracker's numerical library (torch), set when a tracker that uses
    it is built. One: the fusion tracker needs a few ms per frame, and more threads spinning
    against the camera, recorder and event-simulator threads make it 50x slower on a loaded
    2-core computer. ``None``: leave the library's default."""
