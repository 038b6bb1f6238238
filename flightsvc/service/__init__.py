"""The flight service as pipeline stages: observe → perceive → act → publish.

``FlightService(config, source)`` takes any :class:`~flightsvc.drivers.FrameSource` (events too
when the driver has them: the tracker then gets ``Observation(t_us, frame, events)``). ``await
svc.run(duration_s)`` — or ``async with svc: await svc.wait()`` — enters the source, waits for its
first frame (the camera model comes from the source, the image size from that frame), then runs
one ``asyncio.TaskGroup`` of named tasks:

* ``frames``: one observation at a time from :class:`~flightsvc.service.observe.Intake`; the
  :class:`~flightsvc.service.perceive.Perceiver` runs the tracker in its single worker thread;
  the :class:`~flightsvc.service.act.Actuator` turns the result into tracking status, the gimbal
  step, geolocation and target outputs; then MQTT and the recorder
  (:class:`~flightsvc.service.recorder.RecorderThread`, its own thread behind a bounded queue);
* ``mavlink-rx`` (commands, vehicle/gimbal telemetry in), ``mavlink-tick`` (heartbeats, the
  275/276 streams, FOLLOW/LANDING_TARGET at 100 Hz) and ``gimbal`` (gimbal-manager setpoints)
  when there is a link; ``mqtt`` with ``mqtt=``; ``health`` (a snapshot every second,
  :mod:`flightsvc.service.publish`).

Metrics (:attr:`FlightService.stats`) are observed where things happen: ``capture`` (frame arrival
in the driver's slot → taken), ``events`` (the frame's event packet assembled), ``track`` (tracker
update, in the worker), ``frame_to_status`` and ``frame_to_gimbal`` (frame arrival → the first
CAMERA_TRACKING_IMAGE_STATUS / gimbal setpoint that carries that frame's result goes out), ``ack``
(COMMAND_LONG decoded → its COMMAND_ACK sent). ``metrics=`` serves them to Prometheus.

Nothing on the loop waits for perception or disk, so heartbeats and COMMAND_ACKs keep their
timing whatever the tracker costs. The run ends when the source ends, when ``duration_s`` is up or
when it is cancelled (SIGINT/SIGTERM in the CLI); every exit releases the gimbal and closes the
recording readable. A driver failure ends it with that error; a failure on one frame (tracker,
geometry) is logged with its traceback, counted in ``errors`` and the next frame goes on.

Replays (``replay=``, :mod:`flightsvc.replay`): before each frame the recorded telemetry the flight
had for it feeds the geolocation state (instead of the link's) and recorded track commands are
re-issued, so an as-fast-as-possible replay reproduces the recorded tracker output and geolocation
exactly.
"""

from flightsvc.service.config import DEFAULT_TRACKER, ComponentConfig
from flightsvc.service.records import FrameRecord, FrameSink
from flightsvc.service.service import FlightService, monotonic_us

__all__ = ["DEFAULT_TRACKER", "ComponentConfig", "FlightService", "FrameRecord", "FrameSink", "monotonic_us"]
