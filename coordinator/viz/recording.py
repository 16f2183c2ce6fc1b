"""A run as a Rerun recording: the one place that imports the Rerun SDK (the ``viz`` extra).

Core objects: ``Target`` (where a recording goes: a viewer spawned or at an
address, and/or a file), ``require_sdk`` (the SDK, or a one-line error
naming the extra; ``MissingSdk``), ``ViewerUnreachable``, ``Recording`` (``episode(view, link_bytes)`` logs one
``protocol.telemetry.EpisodeView``; ``close``), ``ENTITIES`` and
``TIMELINES``. It computes nothing about the run: what it logs is what the
view holds, laid out for the viewer.

Entity tree (docs/how-to/watch.md):

- ``robot/modules``: a box per module (label: its id, class: its state,
  coloured by ``robot`` annotation context), at every frame on the ``step``
  timeline and at every exchange round on the ``round`` timeline;
- ``robot/com`` (the centre of mass, every frame), ``robot/com_path`` (its
  path over the episode, at the episode's last frame), ``robot/ground``;
- ``robot/links``: the face-neighbour links of the episode's exchange, each
  labelled and coloured by the bytes it carried (when counted);
- ``agreement/value``: each module's value after every round (one series a
  module) on the ``round`` timeline;
- ``metrics/dx``, ``metrics/dx_smoothed``, ``metrics/rounds``,
  ``metrics/alpha``, ``metrics/beta``, ``metrics/bytes_per_module``: one
  point per episode;
- ``events``: every fault and its detection as a text log line.

Timelines: ``episode``; ``step``, the run's frames in order (episode e's
frame t, the robot after t steps, is ``e * (T + 1) + t``); ``round``, the
run's exchange rounds in order; ``time``, the wall clock (live runs only).
"""

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from coordinator.results import WINDOW
from protocol.telemetry import EXCHANGING, HUNG, LOST, STATES, WAITING, EpisodeView

APPLICATION = "dgaps"
TIMELINES = ("episode", "step", "round", "time")
ENTITIES = ("robot/modules", "robot/com", "robot/com_path", "robot/ground", "robot/links", "agreement/value",
            "metrics/dx", "metrics/dx_smoothed", "metrics/rounds", "metrics/alpha", "metrics/beta",
            "metrics/bytes_per_module", "events")
COLOURS = {"acting": (70, 130, 200), "exchanging": (240, 150, 40), "waiting": (120, 190, 90),
           "lost": (210, 50, 50), "hung": (150, 70, 170), "restarted": (235, 200, 40)}
"""The colour of each state (protocol.telemetry.STATES) in the viewer and in drawn frames."""
HALF = 0.45
"""Half the side of a module's box: cells stay apart by a gap."""
WARNING_EVENTS = ("injected", "lost", "not done", "did not rejoin")
"""Fault events logged at WARN; the rest (restarted, rejoined, healed, ...) at INFO."""
INSTALL_HINT = "pip install 'dgaps[viz]'"
METRICS_BATCH = 10
"""Episodes whose metrics, paths and links go out together, one chunk an entity (a chunk carries about 2 KB of schema,
more than such a row): the viewer's plots lag the robot by up to this many episodes."""
BATCH_SECONDS = 2.0
"""How long rows logged one at a time wait to be sent together (how far the viewer's plots lag behind)."""
RUN_RECORDING = "recording.rrd"
"""A run's own recording in its run directory, which ``dgaps watch`` opens."""


class MissingSdk(RuntimeError):
    """The Rerun SDK is not installed."""


class ViewerUnreachable(RuntimeError):
    """The viewer a recording was sent to could not be reached (a file it also went to is whole)."""


def require_sdk():
    """The rerun module; MissingSdk with the install line when the viz extra is missing."""
    try:
        import rerun
    except ImportError:
        raise MissingSdk(f"the Rerun viewer needs the viz extra: {INSTALL_HINT}") from None
    return rerun


@dataclass(frozen=True, slots=True)
class Target:
    """Where a recording goes."""

    viewer: str | None = None
    """"spawn" (start a local viewer), a viewer's address (rerun+http://HOST:PORT/proxy), or None (none)."""
    save: Path | None = None
    """An .rrd file to write, or None."""
    in_run_dir: bool = False
    """Write each run's recording to its run-<r>/RUN_RECORDING (``for_run`` says where)."""

    def __post_init__(self):
        if self.viewer is None and self.save is None and not self.in_run_dir:
            raise ValueError("a recording needs a viewer or a file")
        if self.save is not None and Path(self.save).suffix != ".rrd":
            raise ValueError(f"{self.save}: a recording file ends in .rrd")

    def for_run(self, run_dir: Path) -> "Target":
        """This target for the run in run_dir."""
        return Target(self.viewer, run_dir / RUN_RECORDING) if self.in_run_dir else self

    def flags(self) -> list[str]:
        """The observer's command-line flags for this target (after ``for_run``)."""
        return ([] if self.viewer is None else ["--viewer", self.viewer]) + \
            ([] if self.save is None else ["--save", str(self.save)])


def _strip_colour(share: float) -> tuple[int, int, int]:
    """Grey for a link that carried nothing, to deep orange for the busiest link of the episode."""
    return (int(190 + 50 * share), int(190 - 110 * share), int(190 - 170 * share))


class Recording:
    """One recording of one run (`name`: its recording id) of `modules` modules on `ground`."""

    def __init__(self, target: Target, name: str, modules: int, ground: bool = True,
                 policies: tuple[str, ...] = ()):
        rr = require_sdk()
        self.rr = rr
        self.modules = modules
        # Rows logged one at a time (metrics, paths, links, events) go out in chunks of BATCH_SECONDS, not one
        # chunk an episode: a chunk carries about 2 KB of schema, more than such a row.
        self.rec = rr.RecordingStream(APPLICATION, recording_id=name,
                                      batcher_config=rr.ChunkBatcherConfig(flush_tick=BATCH_SECONDS))
        sinks = []
        if target.viewer == "spawn":
            rr.spawn(connect=False)
            sinks.append(rr.GrpcSink())
        elif target.viewer is not None:
            sinks.append(rr.GrpcSink(target.viewer))
        if target.save is not None:
            Path(target.save).parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(target.save)))
        self.rec.set_sinks(*sinks, default_blueprint=self._blueprint(policies))
        self._dx: list[float] = []
        self._pending: list[dict] = []  # the last frames' logs of episodes not yet sent (``_ends``)
        self._static(ground)

    def _blueprint(self, policies: tuple[str, ...]):
        rrb = self.rr.blueprint
        if policies:
            return rrb.Blueprint(rrb.Horizontal(
                *[rrb.Spatial2DView(origin=f"policies/{p}", name=p) for p in policies]))
        return rrb.Blueprint(rrb.Horizontal(
            rrb.Spatial2DView(origin="robot", name="robot"),
            rrb.Vertical(rrb.TimeSeriesView(origin="metrics", name="metrics"),
                         rrb.TimeSeriesView(origin="agreement", name="agreement"),
                         rrb.TextLogView(origin="events", name="faults")),
            column_shares=[3, 2]))

    def _static(self, ground: bool) -> None:
        rr, rec = self.rr, self.rec
        rec.log("robot", rr.AnnotationContext([(k, name, COLOURS[name]) for k, name in enumerate(STATES)]),
                static=True)
        rec.log("robot/modules", rr.Boxes2D.from_fields(half_sizes=[(HALF, HALF)],
                                                        labels=[str(i) for i in range(self.modules)]), static=True)
        if ground:
            rec.log("robot/ground", rr.LineStrips2D([[(-1e4, -0.5), (1e4, -0.5)]], colors=[(120, 100, 80)]),
                    static=True)
        rec.log("agreement/value", rr.SeriesLines(names=[f"module {i}" for i in range(self.modules)]), static=True)
        rec.log("robot/com_path", rr.LineStrips2D.from_fields(colors=[(40, 40, 40)]), static=True)
        rec.log("robot/links", rr.LineStrips2D.from_fields(radii=[0.08]), static=True)

    # -- one episode ----------------------------------------------------------------
    def episode(self, view: EpisodeView, link_bytes: dict[tuple[int, int], int] | None = None) -> None:
        """Log one episode; link_bytes: (i, j) with i < j -> the bytes that link carried in it (None: not counted)."""
        rr, rec = self.rr, self.rec
        frames = view.steps + 1
        steps = view.episode * frames + np.arange(frames)
        live = bool((view.at > 0).all())
        index = [rr.TimeColumn("step", sequence=steps), rr.TimeColumn("episode", sequence=np.full(frames, view.episode))]
        if live:
            index.append(rr.TimeColumn("time", timestamp=view.at))
        centers = view.positions.reshape(-1, 2).astype(np.float32)
        rec.send_columns("robot/modules", indexes=index, columns=rr.Boxes2D.columns(
            centers=centers, class_ids=view.states.reshape(-1)).partition([view.modules] * frames))
        com = view.positions.mean(axis=1)
        rec.send_columns("robot/com", indexes=index, columns=rr.Points2D.columns(positions=com))
        last = self._at_last_frame(view, steps[-1], live)
        self._rounds(view)
        self._pending.append(self._ends(view, link_bytes, last, com))
        if len(self._pending) >= METRICS_BATCH:
            self._flush()
        self._events(view, last)

    def trial(self, policy: str, times: np.ndarray, frames: np.ndarray) -> None:
        """A test trial of one policy (frames x N x 2 cells at the given steps) under policies/<policy>."""
        rr, rec = self.rr, self.rec
        entity = f"policies/{policy}"
        rec.log(f"{entity}/modules", rr.Boxes2D.from_fields(half_sizes=[(HALF, HALF)],
                                                            labels=[str(i) for i in range(self.modules)]), static=True)
        index = [rr.TimeColumn("step", sequence=times)]
        rec.send_columns(f"{entity}/modules", indexes=index, columns=rr.Boxes2D.columns(
            centers=frames.reshape(-1, 2).astype(np.float32)).partition([frames.shape[1]] * len(frames)))
        rec.send_columns(f"{entity}/com", indexes=index, columns=rr.Points2D.columns(positions=frames.mean(axis=1)))

    def _at_last_frame(self, view: EpisodeView, step: int, live: bool) -> int:
        """Set the stream's time to the episode's last frame; the step."""
        self.rec.set_time("episode", sequence=view.episode)
        self.rec.set_time("step", sequence=int(step))
        if live:
            self.rec.set_time("time", timestamp=float(view.at[-1]))
        return int(step)

    @staticmethod
    def _links(view: EpisodeView, link_bytes) -> tuple[list, list, list]:
        """The exchange's links as strips, their colours and labels (bytes carried)."""
        end = view.positions[-1]
        pairs = sorted({(min(i, j), max(i, j)) for i in range(view.modules) for j in view.faces[i] if j >= 0})
        carried = [None if link_bytes is None else link_bytes.get(p, 0) for p in pairs]
        top = max([c for c in carried if c] or [1])
        return ([[end[i], end[j]] for i, j in pairs], [_strip_colour(0.0 if c is None else c / top) for c in carried],
                [f"{c} B" if c is not None else "" for c in carried])

    def _rounds(self, view: EpisodeView) -> None:
        rr, rec = self.rr, self.rec
        rounds = len(view.values)
        if rounds == 0:
            return
        index = [rr.TimeColumn("round", sequence=view.first_round + np.arange(rounds)),
                 rr.TimeColumn("episode", sequence=np.full(rounds, view.episode))]
        rec.send_columns("agreement/value", indexes=index, columns=rr.Scalars.columns(
            scalars=held_values(view.values).reshape(-1)).partition([view.modules] * rounds))
        # Once a module said it converged it waits; the lost stay as they were at the episode's end.
        done = np.maximum.accumulate(view.converged, axis=0)
        states = np.where(done, WAITING, EXCHANGING).astype(np.uint8)
        end = view.states[-1]
        states = np.where(np.isin(end, (LOST, HUNG)), end, states)
        centers = np.tile(view.positions[-1].astype(np.float32), (rounds, 1))
        rec.send_columns("robot/modules", indexes=index, columns=rr.Boxes2D.columns(
            centers=centers, class_ids=states.reshape(-1)).partition([view.modules] * rounds))

    def _ends(self, view: EpisodeView, link_bytes, step: int, com: np.ndarray) -> dict:
        """What the episode logs once, at its last frame: metrics, the centre of mass's path, the links."""
        self._dx.append(view.dx)
        recent = self._dx[-WINDOW:]
        values = {"dx": view.dx, "dx_smoothed": sum(recent) / len(recent), "rounds": view.rounds,
                  "alpha": view.alpha, "beta": view.beta}
        if link_bytes is not None:
            values["bytes_per_module"] = sum(link_bytes.values()) / view.modules
        return {"episode": view.episode, "step": step, "at": float(view.at[-1]), "values": values, "com": com,
                "links": self._links(view, link_bytes) if len(view.faces) else None}

    def _index(self, rows: list[dict]) -> list:
        rr = self.rr
        index = [rr.TimeColumn("episode", sequence=[r["episode"] for r in rows]),
                 rr.TimeColumn("step", sequence=[r["step"] for r in rows])]
        if all(r["at"] > 0 for r in rows):
            index.append(rr.TimeColumn("time", timestamp=[r["at"] for r in rows]))
        return index

    def _flush(self) -> None:
        """The buffered episodes' metrics, centre-of-mass paths and links, one chunk an entity."""
        rr, rec, rows = self.rr, self.rec, self._pending
        if not rows:
            return
        index = self._index(rows)
        for name in rows[-1]["values"]:
            if all(name in r["values"] for r in rows):
                rec.send_columns(f"metrics/{name}", indexes=index,
                                 columns=rr.Scalars.columns(scalars=[r["values"][name] for r in rows]))
        rec.send_columns("robot/com_path", indexes=index,
                         columns=rr.LineStrips2D.columns(strips=[r["com"] for r in rows]).partition([1] * len(rows)))
        linked = [r for r in rows if r["links"] is not None]
        if linked:
            sizes = [len(r["links"][0]) for r in linked]
            rec.send_columns("robot/links", indexes=self._index(linked), columns=rr.LineStrips2D.columns(
                strips=[s for r in linked for s in r["links"][0]], colors=[c for r in linked for c in r["links"][1]],
                labels=[t for r in linked for t in r["links"][2]]).partition(sizes))
        self._pending = []

    def _events(self, view: EpisodeView, last: int) -> None:
        rr, rec = self.rr, self.rec
        frames = view.steps + 1
        for ev in view.events:
            step = ev.get("step")
            rec.set_time("step", sequence=view.episode * frames + (0 if step is None else min(int(step), frames - 1)))
            if isinstance(ev.get("at"), (int, float)) and ev["at"] > 0:
                rec.set_time("time", timestamp=float(ev["at"]))
            rec.log("events", rr.TextLog(event_text(ev), level="WARN" if ev.get("event") in WARNING_EVENTS else "INFO"))
        rec.set_time("step", sequence=last)

    def close(self) -> None:
        """Flush everything to the sinks and end the recording."""
        self._flush()
        try:
            self.rec.flush()
        except RuntimeError as exc:  # the SDK's word for a gRPC sink that never connected
            raise ViewerUnreachable(f"the Rerun viewer could not be reached: {exc}") from None
        finally:
            self.rec.disconnect()


def held_values(values: np.ndarray) -> np.ndarray:
    """Each module's value at every round: its latest report (a module reports every few rounds, and stops once
    converged), NaN before its first."""
    held = values.copy()
    for r in range(1, len(held)):
        held[r] = np.where(np.isnan(held[r]), held[r - 1], held[r])
    return held


def event_text(ev: dict) -> str:
    """A fault event as one line: what, which module or fault, where."""
    what = ev.get("event", "?")
    parts = [what]
    for key in ("kind", "module", "how", "group"):
        value = ev.get(key)
        if value not in (None, -1):
            parts.append(f"{key} {value}")
    for key in ("episode", "step"):
        if ev.get(key) is not None:
            parts.append(f"{key} {ev[key]}")
    if isinstance(ev.get("seen_ms"), (int, float)) and not math.isnan(ev["seen_ms"]):
        parts.append(f"seen after {ev['seen_ms']:g} ms")
    return ", ".join(parts)
