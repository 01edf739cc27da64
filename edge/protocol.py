"""Acquisition protocol: the schedule of cues a subject follows on calibration day (pure: times in, cues out).

Default protocol = the paper's, as MeganePro acquired it (Gigli et al. 2018, section IV-A and Table I; the
MeganePro dataset description): every task of :func:`edge.taxonomy.protocol_tasks` (10 grasps x 3 objects
x seated/standing = 60 static tasks, then 15 functional tasks: 75 tasks), **4 repetitions** each; each
repetition is a grasp phase of **4.5 s** followed by a rest phase of **3.5 s** (the paper: "Each repetition took
approximately 8 s, containing the actual grasp (4-5 s) and the subsequent transition back to the rest posture
(3-4 s)"; we take the midpoints, as fixed values so the countdown is predictable), a **3 s** pause between
task blocks while the table is rearranged (our synthetic generator's 2-4 s, midpoint) and a **2 s** lead-in.
About 41 minutes in all. Every value is an option of :class:`ProtocolSpec` (and of ``gazegrasp protocol``).

Cues (:class:`edge.wire.ProtocolCue`, one per phase start): ``t`` is the phase start on the protocol's clock,
``duration`` its planned length (0 = open-ended: a pause). A **rest** cue announces the movement that follows
it (``task``, ``object``, ``repetition`` of the next grasp; ``grasp`` = 0 and ``grasp_name`` "rest" because the
subject rests), as MeganePro showed the next movement on the screen during rest; the subject can look at the
object while resting (eye leads hand). A **grasp** cue carries the movement itself. The session ends with an
``end`` phase cue (event "end", or "abort").

Keyboard events (each one is a cue too, so it is recorded and published):
- ``pause``: the current phase stops; cue phase "rest", event "pause", duration 0, the interrupted step's
  task fields. A grasp interrupted this way is incomplete: labelling excludes it.
- ``resume``: the interrupted step starts again from its beginning with its full duration (event "resume").
- ``skip``: the current step ends now and the next one starts (event "skip" on the next step's cue); a grasp
  cut short is excluded from the labels.
- ``abort``: phase "end", event "abort"; nothing follows. A session aborted keeps what was recorded.

Times are seconds on the clock passed in (the peer uses ``time.monotonic()``); the runner never reads a clock.
"""

from __future__ import annotations

import json
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from edge.taxonomy import GRASPS, OBJECTS, Task, protocol_tasks
from edge.wire import ProtocolCue


class ProtocolError(ValueError):
    """A protocol specification (options or JSON file) is invalid."""


@dataclass(frozen=True)
class ProtocolSpec:
    """What to ask of the subject. ``tasks``: indices into :func:`edge.taxonomy.protocol_tasks` (None = all 75)."""

    tasks: tuple[int, ...] | None = None
    repetitions: int = 4
    grasp_s: float = 4.5
    rest_s: float = 3.5
    block_pause_s: float = 3.0
    lead_in_s: float = 2.0

    def __post_init__(self) -> None:
        n = len(protocol_tasks())
        if self.tasks is not None:
            if not self.tasks:
                raise ProtocolError("tasks must not be empty")
            bad = [t for t in self.tasks if not (isinstance(t, int) and 0 <= t < n)]
            if bad:
                raise ProtocolError(f"task indices must be integers in [0, {n}), got {bad}")
        if not (isinstance(self.repetitions, int) and self.repetitions >= 1):
            raise ProtocolError(f"repetitions must be an integer >= 1, got {self.repetitions!r}")
        for name in ("grasp_s", "rest_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v > 0):
                raise ProtocolError(f"{name} must be > 0 seconds, got {v!r}")
        for name in ("block_pause_s", "lead_in_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and v >= 0):
                raise ProtocolError(f"{name} must be >= 0 seconds, got {v!r}")

    @property
    def task_list(self) -> tuple[Task, ...]:
        all_tasks = protocol_tasks()
        return all_tasks if self.tasks is None else tuple(all_tasks[i] for i in self.tasks)

    @property
    def task_ids(self) -> tuple[int, ...]:
        return tuple(range(len(protocol_tasks()))) if self.tasks is None else self.tasks

    def to_json(self) -> dict[str, Any]:
        return {"tasks": None if self.tasks is None else list(self.tasks), "repetitions": self.repetitions,
                "grasp_s": self.grasp_s, "rest_s": self.rest_s, "block_pause_s": self.block_pause_s,
                "lead_in_s": self.lead_in_s}

    @classmethod
    def from_json(cls, data: Any, where: str = "protocol") -> ProtocolSpec:
        if not isinstance(data, dict):
            raise ProtocolError(f"{where}: expected a JSON object")
        unknown = set(data) - set(cls().to_json())
        if unknown:
            raise ProtocolError(f"{where}: unknown field(s) {sorted(unknown)}")
        tasks = data.get("tasks")
        if tasks is not None and not isinstance(tasks, list):
            raise ProtocolError(f"{where}: field 'tasks' must be a list of task indices or null")
        try:
            return cls(**{**data, "tasks": None if tasks is None else tuple(tasks)})
        except ProtocolError as exc:
            raise ProtocolError(f"{where}: {exc}") from None

    @classmethod
    def from_file(cls, path: str | Path) -> ProtocolSpec:
        p = Path(path)
        try:
            data = json.loads(p.read_text())
        except OSError as exc:
            raise ProtocolError(f"{p}: cannot read ({exc.strerror})") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise ProtocolError(f"{p}: not valid JSON ({exc})") from None
        return cls.from_json(data, str(p))


@dataclass(frozen=True)
class Step:
    """One planned phase: ``phase`` "rest" | "grasp"; for rest, the task fields announce the next movement."""

    phase: str
    duration: float
    task: int = -1
    grasp: int = 0
    object: str = ""
    repetition: int = 0
    description: str = ""


def plan_steps(spec: ProtocolSpec) -> list[Step]:
    """The planned phases: lead-in rest, then per task and repetition a grasp and a rest (plus the block pause
    after a task's last repetition, merged into that rest)."""
    steps: list[Step] = []
    tasks = list(zip(spec.task_ids, spec.task_list, strict=True))
    movements = [(tid, task, rep) for tid, task in tasks for rep in range(1, spec.repetitions + 1)]

    def announce(duration: float, nxt) -> Step:
        if nxt is None:
            return Step("rest", duration)
        tid, task, rep = nxt
        return Step("rest", duration, tid, 0, OBJECTS[task.object], rep, task.description)

    if spec.lead_in_s > 0:
        steps.append(announce(spec.lead_in_s, movements[0]))
    for i, (tid, task, rep) in enumerate(movements):
        steps.append(Step("grasp", spec.grasp_s, tid, task.grasp, OBJECTS[task.object], rep, task.description))
        nxt = movements[i + 1] if i + 1 < len(movements) else None
        pause = spec.block_pause_s if rep == spec.repetitions and nxt is not None else 0.0
        steps.append(announce(spec.rest_s + pause, nxt))
    return steps


def planned_duration(spec: ProtocolSpec) -> float:
    return float(sum(s.duration for s in plan_steps(spec)))


@dataclass
class ProtocolRunner:
    """Runs the planned steps against a clock the caller passes (``start(t)``, ``poll(t)``, keyboard events).

    Each method returns the cues to publish now (in order). ``remaining(t)`` is the countdown of the current
    phase, ``current`` the step in progress (None before start / after the end).
    """

    spec: ProtocolSpec
    run_id: str = field(default_factory=lambda: uuid.uuid4().hex[:12])

    def __post_init__(self) -> None:
        self.steps = plan_steps(self.spec)
        self.index = -1  # current step
        self.phase_start = 0.0
        self.paused_at: float | None = None
        self.finished = False
        self.seq = 0
        self.log: list[ProtocolCue] = []

    # ------------------------------------------------------------------ state
    @property
    def current(self) -> Step | None:
        return self.steps[self.index] if 0 <= self.index < len(self.steps) and not self.finished else None

    @property
    def paused(self) -> bool:
        return self.paused_at is not None

    def remaining(self, t: float) -> float:
        step = self.current
        if step is None:
            return 0.0
        if self.paused_at is not None:
            return step.duration
        return max(0.0, self.phase_start + step.duration - t)

    @property
    def progress(self) -> tuple[int, int]:
        """(movements started, movements planned)."""
        grasps = [i for i, s in enumerate(self.steps) if s.phase == "grasp"]
        return sum(1 for i in grasps if i <= self.index), len(grasps)

    # ------------------------------------------------------------------ cues
    def _cue(self, t: float, step: Step | None, event: str, phase: str | None = None,
             duration: float | None = None) -> ProtocolCue:
        if step is None:
            step = Step("end", 0.0)
        phase = phase or step.phase
        grasp = step.grasp if phase == "grasp" else 0
        cue = ProtocolCue(self.seq, float(t), float(step.duration if duration is None else duration), phase,
                          step.task, grasp, GRASPS[grasp], step.object, step.repetition, event, self.run_id)
        self.seq += 1
        self.log.append(cue)
        return cue

    def _enter(self, index: int, t: float, event: str = "cue") -> list[ProtocolCue]:
        self.index = index
        self.phase_start = t
        if index >= len(self.steps):
            self.finished = True
            return [self._cue(t, None, "end", "end", 0.0)]
        return [self._cue(t, self.steps[index], event)]

    def start(self, t: float) -> list[ProtocolCue]:
        if self.index >= 0:
            return []
        return self._enter(0, t)

    def poll(self, t: float) -> list[ProtocolCue]:
        """The phase change due at time ``t``, if any. The next phase starts at ``t`` (when it is shown), not at
        the planned instant: a late caller (a busy machine) lengthens the phase instead of back-dating the cue."""
        if self.finished or self.index < 0 or self.paused_at is not None:
            return []
        if t < self.phase_start + self.steps[self.index].duration:
            return []
        return self._enter(self.index + 1, t)

    def pause(self, t: float) -> list[ProtocolCue]:
        if self.finished or self.index < 0 or self.paused_at is not None:
            return []
        out = self.poll(t)
        if self.finished:
            return out
        self.paused_at = t
        return out + [self._cue(t, self.steps[self.index], "pause", "rest", 0.0)]

    def resume(self, t: float) -> list[ProtocolCue]:
        if self.paused_at is None or self.finished:
            return []
        self.paused_at = None
        return self._enter(self.index, t, "resume")

    def skip(self, t: float) -> list[ProtocolCue]:
        if self.finished or self.index < 0:
            return []
        out = self.poll(t) if self.paused_at is None else []
        if self.finished:
            return out
        self.paused_at = None
        return out + self._enter(self.index + 1, t, "skip")  # past the last step: the "end" cue

    def abort(self, t: float) -> list[ProtocolCue]:
        if self.finished:
            return []
        return self._finish(t, "abort")

    def _finish(self, t: float, event: str) -> list[ProtocolCue]:
        self.finished = True
        self.paused_at = None
        self.index = len(self.steps)
        return [self._cue(t, None, event, "end", 0.0)]
