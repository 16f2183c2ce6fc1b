"""A run directory as TensorBoard runs: one per (condition, run), a point per episode.

Core objects: ``TAGS`` (scalar tag -> what it is), ``BYTES_TAG``, ``require_writer`` (a clear
error before any run when tensorboardX is missing) and ``log_run_dir`` (write
the event files of a run directory's finished runs).

Layout: ``LOGDIR/<name>/run-<r>/events.out.tfevents.*``, with ``name`` the
condition for ``dgaps run`` and ``<scenario>/<label>`` for ``dgaps
experiment``, so ``tensorboard --logdir LOGDIR`` lists every (condition, run).
Each episode is one event (step = episode index) holding every tag.

The values are ``run-<r>/metrics.csv``'s, read back after the run: both
engines and resumed runs give the same TensorBoard runs, and a run's folder
is written whole (its old event files replaced). A zenoh run also gets
``BYTES_TAG``, the sealed bytes its processes put on the wire per episode
(``run-<r>/wire/``, ``coordinator.analysis.bandwidth.sealed_sent_per_episode``);
the in-process engine sends no messages, so its runs have no bytes.

The writer is tensorboardX's ``EventsWriter`` (its record writer, without
``SummaryWriter``'s queue to a thread, which costs about 90 us per scalar
here against about 20 us per six-scalar event, with the ``crc32c`` package).
"""

import time
from pathlib import Path

from coordinator import results
from coordinator.analysis.errors import AnalysisError

TAGS = {
    "dx": "centre-of-mass displacement of the episode",
    "dx_smoothed": f"dx averaged over the last {results.WINDOW} episodes",
    "alpha": "learning rate (before any alpha_scale)",
    "beta": "inverse temperature",
    "moves": "successful module moves",
    "rounds": "exchange rounds",
}
"""The tags of metrics.csv's columns, logged for every run."""
BYTES_TAG = "bytes"
"""Sealed bytes every process of a zenoh run put on the wire in the episode (every kind of message)."""
EVENT_PREFIX = "events"
"""tensorboardX names the file events.out.tfevents.<time>.<host>."""


def require_writer() -> None:
    """Raise AnalysisError naming the extra to install when tensorboardX is missing."""
    try:
        import tensorboardX  # noqa: F401
    except ImportError:
        raise AnalysisError("--tensorboard needs tensorboardX: pip install -e '.[tensorboard]'") from None


def log_run_dir(out: Path, logdir: Path, name: str, runs: list[int]) -> list[Path]:
    """Write LOGDIR/name/run-<r>/ for each of the given runs of run directory out; return those folders."""
    from tensorboardX.event_file_writer import EventsWriter
    from tensorboardX.proto.event_pb2 import Event
    from tensorboardX.proto.summary_pb2 import Summary

    from coordinator.analysis.bandwidth import sealed_sent_per_episode

    written = []
    for r in sorted(runs):
        cols = results.read_metrics(results.run_dir(out, r) / "metrics.csv")
        cols["dx_smoothed"] = results.smoothed(cols["dx"])
        sent = sealed_sent_per_episode(results.run_dir(out, r), cols["episode"])
        folder = Path(logdir) / name / f"run-{r}"
        folder.mkdir(parents=True, exist_ok=True)
        for old in folder.glob(f"{EVENT_PREFIX}.out.tfevents.*"):
            old.unlink()
        writer = EventsWriter(str(folder / EVENT_PREFIX))
        now = time.time()
        values = [(tag, cols[tag].tolist()) for tag in TAGS]
        if sent is not None:
            values.append((BYTES_TAG, sent.tolist()))
        for k, episode in enumerate(cols["episode"].tolist()):
            summary = Summary(value=[Summary.Value(tag=tag, simple_value=v[k]) for tag, v in values])
            writer.write_event(Event(wall_time=now, step=int(episode), summary=summary))
        writer.close()
        written.append(folder)
    return written
