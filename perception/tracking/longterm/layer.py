"""The long-term layer (seed C, Fig. 2, classical parts): a tracker that knows when it has lost the
target, says so, and finds it again. It wraps any :class:`~perception.tracking.base.Tracker`.

Per :meth:`LongTermTracker.update` (frame counter ``i``; a step without a frame is passed to the
local tracker untouched, or reported ``LOST`` while searching):

1. **CME** (:mod:`.motion`): the frame is downscaled and its corners found; the camera motion from
   the latest reliable frame among the last ``reference_age`` (:class:`~.motion.ReferenceBuffer`)
   maps that frame's box into this frame: the *prior* (:attr:`LongTermTracker.prior`, one more
   re-detection candidate while searching). A local tracker that implements
   :class:`Repositionable` (the fusion tracker) also has its search region moved before it runs:
   its own last box moved by the camera motion since the previous frame (the reference's motion
   when the reference is the previous frame, else composed from this and the previous frame's
   motion from the same reference), only when that moves a box edge by ``reposition_px`` or
   more (a still camera's estimate is sub-pixel noise the local search absorbs; so a still
   camera leaves the local tracker's results bit-identical).
2. **Local tracker**, then the **evidence** (:class:`~.switcher.Evidence`): its score, its PSR
   when it has one (:class:`ReportsConfidence`, e.g. ``FusionTracker.confidence``), and the
   verifier's similarity of its box to the stored reliable samples.
3. **Switcher** (:mod:`.switcher`): a confident frame returns the local tracker's result
   *unchanged* (so nothing changes where nothing is lost); the first ``coast_frames`` low frames
   report ``COASTING`` with the local box, further ones ``LOST`` with no box; at ``patience``
   consecutive low frames the layer starts searching.
4. **Updater** (:mod:`.updater`): only frames the gate passes are added to the bounded sample
   memory (every ``sample_interval`` frames at most), taught to the verifier and kept as CME
   references. A local tracker that implements :class:`GatedLearning` (the fusion tracker) keeps
   its model update pending during ``update``; the layer applies it unless the frame is low
   (``veto_local``), so a box the verifier rejects does not teach the local model either.
5. **Re-detection** (:mod:`.redetect`), every ``redetect_interval`` frames while searching:
   template candidates from the first (operator) and the latest reliable sample, event blobs when
   the observation has events on the frame's sensor size, and the prior; Algorithm 1's shape
   filter against the latest reliable box; the verifier scores them; the best at or above
   ``accept_similarity`` (seed C's ``t^S``) re-initialises the local tracker and the frame reports
   ``REDETECTED`` with that box (the CME references are dropped: the track is discontinuous, and
   a re-detected frame never serves as one). Otherwise ``LOST`` with ``box=None`` and the best
   candidate's similarity as the score. With ``resume_frames`` set, a local tracker that reports
   its PSR keeps running while searching (model update dropped) and ``resume_frames`` sure frames
   in a row end the search at its box (``REDETECTED``, no re-initialisation).

Initialised without a frame (an event-only stream), the layer has nothing to verify against and
passes the local tracker through until the next :meth:`LongTermTracker.initialize`.

Pure: no files, clocks for results, or global state; ``last_phase_ms`` times the phases for the
service's latency breakdown (:class:`~perception.tracking.base.PhaseTimed`), as the fusion
tracker's does.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

from perception.boxes import clip_px
from perception.events import count_frame
from perception.tracking.base import Tracker
from perception.tracking.longterm._protocols import GatedLearning, ReportsConfidence, Repositionable
from perception.tracking.longterm.motion import (
    CameraMotion,
    MotionConfig,
    MotionFrame,
    ReferenceBuffer,
    estimate_motion,
    prepare_frame,
    relative_motion,
    warp_box,
)
from perception.tracking.longterm.redetect import (
    Candidate,
    RedetectConfig,
    Template,
    event_candidates,
    filter_shape,
    template_candidates,
)
from perception.tracking.longterm.switcher import Evidence, SwitcherConfig, SwitcherState, advance
from perception.tracking.longterm.updater import (
    DEFAULT_MIN_CROP_PX,
    SampleMemory,
    UpdateGate,
    context_box,
    make_sample,
    should_update,
)
from perception.tracking.longterm.verifier import NCCVerifier, ObservesFrames, SimilarityThresholds, Verifier
from perception.types import BoxPx, Observation, TrackResult, TrackState

__all__ = ["GatedLearning", "LongTermConfig", "LongTermTracker", "ReportsConfidence", "Repositionable"]


@dataclass(frozen=True, slots=True)
class LongTermConfig:
    """Settings of the layer (module docstring); the parts' own configs nest."""

    switcher: SwitcherConfig = field(default_factory=SwitcherConfig)
    gate: UpdateGate = field(default_factory=UpdateGate)
    motion: MotionConfig = field(default_factory=MotionConfig)
    redetect: RedetectConfig = field(default_factory=RedetectConfig)
    cme: bool = True
    """Estimate camera motion every frame (off: no prior, no reference frames)."""
    reposition: bool = True
    """Move a :class:`Repositionable` local tracker's search region by the camera motion."""
    reposition_px: float = 2.0
    """Least movement of a box edge (pixels) by the camera motion since the previous frame for a
    reposition; smaller motions are left to the local tracker's own search."""
    veto_local: bool = True
    """Drop a :class:`GatedLearning` local tracker's model update on low-confidence frames."""
    reference_age: int = 10
    """The CME reference is the latest reliable frame among this many (seed C: 10)."""
    memory_size: int = 8
    """Reliable samples kept (the operator's first one pinned)."""
    sample_interval: int = 5
    """Frames between two samples added to the memory."""
    min_crop_px: float = DEFAULT_MIN_CROP_PX
    """Smallest side of the context box samples and verified boxes are cut from."""
    coast_frames: int = 1
    """Low-confidence frames reported ``COASTING`` (with the local box) before ``LOST`` (no box).
    Small on purpose: Anti-UAV accuracy rewards reporting absence, and the issue asks for "no
    target" on ≥ 90 % of absent frames."""
    accept_similarity: float = NCCVerifier.thresholds.accept
    """Seed C's ``t^S``: the least verifier score for a candidate to re-initialise the tracker
    (the defaults of this and of ``switcher``'s and ``gate``'s ``min_similarity`` are the NCC
    verifier's; :meth:`with_thresholds` sets another verifier's)."""
    redetect_interval: int = 1
    """While searching, re-detect on every this-many-th frame (the others report ``LOST``)."""
    resume_frames: int = 0
    """While searching, keep running a :class:`ReportsConfidence` local tracker (its model update
    dropped) and end the search where it is after this many frames in a row on which it is sure
    (score and PSR at least the switcher's ``unsure_score`` / ``unsure_psr``), reported
    ``REDETECTED``; 0: the search ends by re-detection only. For a verifier fooled by a shadow
    while the DCF holds the target (docs/NOTES.md, sessions 13-14)."""
    templates_per_pass: int = 2
    """Templates matched per re-detection pass: the first (operator) sample and the latest ones."""
    use_events: bool = True
    """Add event-activity blobs to the candidates when the observation has events."""
    event_min_count: int = 2
    """Per-pixel event count for a pixel to join an activity blob."""

    def __post_init__(self) -> None:
        ints = {"reference_age": 1, "memory_size": 1, "sample_interval": 1, "coast_frames": 0,
                "redetect_interval": 1, "resume_frames": 0, "templates_per_pass": 1, "event_min_count": 1}
        for name, least in ints.items():
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                raise ValueError(f"{name} must be an int >= {least}, got {value!r}")
        if not (math.isfinite(self.min_crop_px) and self.min_crop_px >= 3.0):
            raise ValueError(f"min_crop_px must be finite and >= 3, got {self.min_crop_px}")
        if not (math.isfinite(self.reposition_px) and self.reposition_px >= 0.0):
            raise ValueError(f"reposition_px must be finite and >= 0, got {self.reposition_px}")
        if not math.isfinite(self.accept_similarity):
            raise ValueError(f"accept_similarity must be finite, got {self.accept_similarity}")
        if self.coast_frames >= self.switcher.patience:
            raise ValueError(f"coast_frames ({self.coast_frames}) must be below switcher.patience "
                             f"({self.switcher.patience})")

    @property
    def thresholds(self) -> SimilarityThresholds:
        """The three similarity thresholds (switcher, update gate, re-detection) as one value."""
        return SimilarityThresholds(self.switcher.min_similarity, self.gate.min_similarity,
                                    self.accept_similarity, self.switcher.agree)

    def with_thresholds(self, thresholds: SimilarityThresholds) -> LongTermConfig:
        """This config with a verifier's similarity thresholds (:attr:`Verifier.thresholds`)."""
        return dataclasses.replace(
            self, switcher=dataclasses.replace(self.switcher, min_similarity=thresholds.low,
                                               agree=thresholds.agree),
            gate=dataclasses.replace(self.gate, min_similarity=thresholds.learn),
            accept_similarity=thresholds.accept)


def to_gray(image: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """A uint8 ``H x W`` view of a frame (BGR frames converted with OpenCV's weights)."""
    if image.ndim == 2:
        return image
    return np.asarray(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY), dtype=np.uint8)


class LongTermTracker:
    """A :class:`~perception.tracking.base.Tracker` that wraps ``local`` in the long-term layer.

    ``name`` is the local tracker's with ``+lt``. ``verifier`` defaults to :class:`NCCVerifier`;
    ``config`` to ``LongTermConfig()`` with the verifier's own similarity thresholds.
    After each :meth:`update`: :attr:`motion` (the CME estimate, ``None`` without a reference),
    :attr:`prior` (the reference box moved by it), :attr:`evidence` (``None`` on search frames),
    :attr:`searching`, :attr:`repositioned` (the box the local tracker was moved to before it
    ran, else ``None``), :attr:`last_phase_ms` (``cme``, ``local``, ``verify``, ``redetect``,
    plus the local tracker's own phases under their own names, e.g. the fusion tracker's
    ``voxelise``, which the service reads). A :class:`GatedLearning` local tracker gets
    ``defer_learning`` set here when ``config.veto_local``.
    """

    def __init__(self, local: Tracker, config: LongTermConfig | None = None,
                 verifier: Verifier | None = None) -> None:
        self.local = local
        self.verifier: Verifier = verifier if verifier is not None else NCCVerifier()
        self.config = (config if config is not None
                       else LongTermConfig().with_thresholds(self.verifier.thresholds))
        self.name = f"{local.name}+lt"
        self._phases: dict[str, float] = {}
        self.last_phase_ms: Mapping[str, float] = self._phases
        self.motion: CameraMotion | None = None
        self.prior: BoxPx | None = None
        self.evidence: Evidence | None = None
        self.searching = False
        self.repositioned: BoxPx | None = None
        self._gated: GatedLearning | None = None
        """The local tracker, when the layer settles its model updates."""
        if self.config.veto_local and isinstance(local, GatedLearning):
            local.defer_learning = True
            self._gated = local
        self._observes: ObservesFrames | None = (
            self.verifier if isinstance(self.verifier, ObservesFrames) else None)
        """The verifier, when it scores clips and wants every frame."""
        self._movable: Repositionable | None = local if isinstance(local, Repositionable) else None
        """The local tracker, when its search can be moved."""
        self._local_box: BoxPx | None = None
        """The local tracker's last box (what a reposition moves)."""
        self._motion_from: tuple[int, CameraMotion] | None = None
        """This frame's reference index and the (ok) motion from it."""
        self._prev_motion: tuple[int, CameraMotion] | None = None
        """The same for the previous frame."""
        self._blind = False
        """Initialised without a frame: the local tracker passes through."""
        self._memory = SampleMemory(self.config.memory_size, self.config.sample_interval)
        self._refs = ReferenceBuffer(self.config.reference_age)
        self._switch = SwitcherState()
        self._index = -1
        self._sure_run = 0
        """Consecutive sure local frames while searching (``resume_frames``)."""
        self._ready = False

    def __repr__(self) -> str:
        return f"LongTermTracker({self.local!r}, verifier={self.verifier!r})"

    @contextmanager
    def _timed(self, phase: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self._phases[phase] = self._phases.get(phase, 0.0) + (time.perf_counter() - t0) * 1e3

    # ------------------------------------------------------------------ protocol
    def initialize(self, obs: Observation, box: BoxPx) -> None:
        """Start from scratch on ``box`` in ``obs``. The first sample is the box's crop (its part
        inside the image when it overlaps the border); without a frame the layer passes the local
        tracker through (module docstring)."""
        gray = sample = None
        if obs.frame is not None:
            gray = to_gray(obs.frame.image)
            sample = make_sample(gray, box, obs.t_us, self.config.min_crop_px)
            inside = clip_px(box, gray.shape[1], gray.shape[0])
            if sample is None and inside is not None:  # an operator's box over the image border
                sample = make_sample(gray, inside, obs.t_us, self.config.min_crop_px)
            if sample is None:
                raise ValueError(f"{self.name}: init box {box} is empty or outside the image")
        self._ready = False
        self.local.initialize(obs, box)
        self.motion, self.prior, self.evidence, self.repositioned = None, None, None, None
        self.last_phase_ms = self._phases = {}
        self._prev_motion = self._motion_from = None
        self._local_box = box
        self._switch = SwitcherState()
        self._index = self._sure_run = 0
        self.searching = False
        self._refs.clear()
        self._blind = gray is None or sample is None
        if gray is not None and sample is not None:
            self._observe(gray, obs)
            self.verifier.initialize(gray, box)
            self._memory.reset(sample, 0)
            if self.config.cme:
                self._refs.push(0, prepare_frame(gray, self.config.motion), box, reliable=True)
        self._ready = True

    def update(self, obs: Observation) -> TrackResult:
        """One step (module docstring)."""
        if not self._ready:
            raise RuntimeError(f"{self.name}: update() called before initialize()")
        self._index += 1
        self.last_phase_ms = self._phases = {}
        self.evidence, self.repositioned = None, None
        if obs.frame is None or self._blind:
            return self._frameless(obs)
        gray = to_gray(obs.frame.image)
        with self._timed("verify"):
            self._observe(gray, obs)
        with self._timed("cme"):
            mframe = self._camera_motion(gray)
        if self.searching:
            return self._search(obs, gray)
        self._reposition()
        result = self._local_update(obs)
        with self._timed("verify"):
            evidence = self._evidence(gray, result)
        self.evidence = evidence
        self._switch = advance(self._switch, evidence, self.config.switcher)
        self._settle(self._switch.low_run == 0)
        if self._switch.low_run == 0:
            self._learn(obs, gray, mframe, result, evidence)
            return result
        if self._switch.uncertain:
            self.searching = True
            return self._search(obs, gray)
        if self._switch.low_run <= self.config.coast_frames and result.box is not None:
            return TrackResult(obs.t_us, result.box, _finite(evidence.similarity), TrackState.COASTING)
        return self._lost(obs, _finite(evidence.similarity))

    # ------------------------------------------------------------------ steps
    def _frameless(self, obs: Observation) -> TrackResult:
        """A step with nothing to verify or search in: the local tracker's, or LOST while searching."""
        self.motion, self.prior = None, None
        self._prev_motion = self._motion_from = None
        if self.searching:
            return self._lost(obs, 0.0)
        result = self._local_update(obs)
        self._settle(True)
        return result

    def _observe(self, gray: npt.NDArray[np.uint8], obs: Observation) -> None:
        """Show a clip verifier (:class:`~.verifier.ObservesFrames`) this frame and its events."""
        if self._observes is not None:
            self._observes.observe(gray, obs.events)

    def _settle(self, learn: bool) -> None:
        """Let a gated local tracker apply (``learn``) or drop this frame's model update."""
        if self._gated is not None:
            self._gated.settle(learn)

    def _reposition(self) -> None:
        """Move a :class:`Repositionable` local tracker's search by the camera motion since the
        previous frame (module docstring, step 1)."""
        cfg, box, local = self.config, self._local_box, self._movable
        if not cfg.reposition or box is None or local is None:
            return
        step = self._step_motion()
        if step is None:
            return
        moved = warp_box(box, step)
        edges = (moved.x - box.x, moved.y - box.y, moved.x + moved.w - box.x - box.w,
                 moved.y + moved.h - box.y - box.h)
        if max(map(abs, edges)) >= cfg.reposition_px:
            local.reposition(moved)
            self.repositioned = moved

    def _step_motion(self) -> CameraMotion | None:
        """The camera motion from the previous frame to this one, when it is known."""
        now, before = self._motion_from, self._prev_motion
        if now is None:
            return None
        ref, motion = now
        if ref == self._index - 1:
            return motion
        if before is None or before[0] != ref:
            return None
        step = relative_motion(motion, before[1])
        return step if step.ok else None

    def _local_update(self, obs: Observation) -> TrackResult:
        with self._timed("local"):
            result = self.local.update(obs)
        self._local_box = result.box
        phases = getattr(self.local, "last_phase_ms", None)  # PhaseTimed, duck-typed (cheaper)
        if isinstance(phases, Mapping):
            for key, value in phases.items():
                if isinstance(key, str) and isinstance(value, int | float) and key not in self._phases:
                    self._phases[key] = float(value)
        return result

    def _camera_motion(self, gray: npt.NDArray[np.uint8]) -> MotionFrame | None:
        """Prepare the frame and estimate the motion from the reference (sets motion, prior)."""
        self.motion, self.prior = None, None
        self._prev_motion, self._motion_from = self._motion_from, None
        ref = self._refs.reference(self._index) if self.config.cme else None
        if ref is None and (self.searching or not self.config.cme):
            return None  # a search frame never becomes a reference: nothing to prepare it for
        mframe = prepare_frame(gray, self.config.motion)
        if ref is not None:
            self.motion = estimate_motion(ref.frame, mframe, self.config.motion)
            if self.motion.ok:
                self.prior = warp_box(ref.box, self.motion)
                self._motion_from = (ref.index, self.motion)
        return mframe

    def _evidence(self, gray: npt.NDArray[np.uint8], result: TrackResult) -> Evidence:
        psr = float(self.local.confidence.psr) if isinstance(self.local, ReportsConfidence) else None
        if result.box is None:
            return Evidence(score=float(result.score), psr=psr, similarity=math.nan, has_box=False)
        similarity = self._similarities(gray, [result.box])[0]
        return Evidence(score=float(result.score), psr=psr, similarity=similarity)

    def _similarities(self, gray: npt.NDArray[np.uint8], boxes: list[BoxPx]) -> tuple[float, ...]:
        regions = [context_box(b, self.config.min_crop_px) for b in boxes]
        return self.verifier.score(gray, regions, self._memory.samples)

    def _learn(self, obs: Observation, gray: npt.NDArray[np.uint8], mframe: MotionFrame | None,
               result: TrackResult, evidence: Evidence) -> None:
        """A confident frame: memory, verifier and CME reference when the update gate passes."""
        reliable = result.box is not None and should_update(evidence, self.config.gate)
        if reliable and result.box is not None:
            sample = make_sample(gray, result.box, obs.t_us, self.config.min_crop_px)
            if sample is not None and self._memory.offer(sample, self._index):
                self.verifier.learn(gray, result.box)
        if mframe is not None and result.box is not None:
            self._refs.push(self._index, mframe, result.box, reliable=reliable)

    def _candidates(self, obs: Observation, gray: npt.NDArray[np.uint8]) -> list[Candidate]:
        cfg = self.config
        samples = self._memory.samples
        k = cfg.templates_per_pass
        chosen = samples[:1] + (samples[1:][-(k - 1):] if k > 1 else ())
        templates = [Template(s.crop, s.target_frac) for s in chosen]
        found = list(template_candidates(gray, templates, cfg.redetect))
        events = obs.events
        if cfg.use_events and events is not None and (events.width, events.height) == gray.shape[::-1]:
            counts = count_frame(events.events, events.width, events.height).sum(axis=0)
            found += event_candidates(counts, cfg.redetect.top_k, min_count=cfg.event_min_count)
        if self.prior is not None:
            found.append(Candidate(self.prior, 0.0, "prior"))
        height, width = gray.shape
        inside = [Candidate(b, c.score, c.source) for c in found
                  if (b := clip_px(c.box, width, height)) is not None]
        latest = self._memory.latest
        return list(filter_shape(inside, latest.box, cfg.redetect.limits)) if latest is not None else []

    def _search(self, obs: Observation, gray: npt.NDArray[np.uint8]) -> TrackResult:
        """One re-detection pass (or a ``LOST`` frame between passes)."""
        self._switch = SwitcherState(self._switch.low_run, uncertain=True)
        if self.config.resume_frames and isinstance(self.local, ReportsConfidence):
            resumed = self._resume(obs, self.local)
            if resumed is not None:
                return resumed
        if self._index % self.config.redetect_interval:
            return self._lost(obs, 0.0)
        with self._timed("redetect"):
            candidates = self._candidates(obs, gray)
            scores = self._similarities(gray, [c.box for c in candidates]) if candidates else ()
        if not scores:
            return self._lost(obs, 0.0)
        best = int(np.argmax(scores))
        if not scores[best] >= self.config.accept_similarity:
            return self._lost(obs, _finite(scores[best]))
        return self._reacquire(obs, candidates[best].box, scores[best])

    def _resume(self, obs: Observation, local: ReportsConfidence) -> TrackResult | None:
        """The local tracker's step while searching (``LongTermConfig.resume_frames``)."""
        self._settle(False)
        result = self._local_update(obs)
        self._settle(False)
        sw = self.config.switcher
        sure = (result.box is not None and result.score >= sw.unsure_score
                and float(local.confidence.psr) >= sw.unsure_psr)
        self._sure_run = self._sure_run + 1 if sure else 0
        if result.box is None or self._sure_run < self.config.resume_frames:
            return None
        self._switch, self.searching, self._sure_run = SwitcherState(), False, 0
        return TrackResult(obs.t_us, result.box, float(result.score), TrackState.REDETECTED)

    def _reacquire(self, obs: Observation, box: BoxPx, score: float) -> TrackResult:
        try:
            self.local.initialize(obs, box)
        except ValueError:  # e.g. a box too thin for the local tracker after rounding
            return self._lost(obs, _finite(score))
        self._refs.clear()
        self._switch, self._sure_run = SwitcherState(), 0
        self.searching = False
        self._local_box, self._prev_motion, self._motion_from = box, None, None
        return TrackResult(obs.t_us, box, float(score), TrackState.REDETECTED)

    @staticmethod
    def _lost(obs: Observation, score: float) -> TrackResult:
        return TrackResult(obs.t_us, None, score, TrackState.LOST)


def _finite(value: float, default: float = 0.0) -> float:
    return value if math.isfinite(value) else default
