"""A recording read back with Rerun's own tools: ``rerun rrd verify``, and its chunks as columns.

Core objects: ``verify`` (the SDK's ``rerun rrd verify`` on a file, with
the usage analytics of that command line off: ``analytics_off_env``),
``Readback`` (``read(path)``: the frames of ``robot/modules`` on the step
timeline, each metric per episode, the event lines, the rounds' values,
the links' labels) for tests and for
``coordinator.viz.frames``.
"""

import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from coordinator.viz.recording import require_sdk


def analytics_off_env(home: Path) -> dict:
    """An environment in which the Rerun command line keeps its configuration under home, with analytics off."""
    env = {**os.environ, "XDG_CONFIG_HOME": str(home / "config"), "XDG_DATA_HOME": str(home / "data")}
    subprocess.run([sys.executable, "-m", "rerun", "analytics", "disable"], env=env, check=True,
                   capture_output=True, timeout=60)
    return env


def verify(path: Path, env: dict | None = None) -> str:
    """What ``rerun rrd verify`` says of path; ValueError with its output when it fails."""
    require_sdk()
    with tempfile.TemporaryDirectory() as home:
        env = env if env is not None else analytics_off_env(Path(home))
        done = subprocess.run([sys.executable, "-m", "rerun", "rrd", "verify", str(path)], env=env,
                              capture_output=True, text=True, timeout=120)
    if done.returncode != 0:
        raise ValueError(f"rerun rrd verify {path}: {done.stderr.strip() or done.stdout.strip()}")
    return (done.stdout + done.stderr).strip()


@dataclass
class Readback:
    """What a recording holds, by entity."""

    frames: dict[int, tuple[int, np.ndarray, np.ndarray]] = field(default_factory=dict)
    """step -> (episode, N x 2 box centres, N states) of robot/modules on the step timeline."""
    metrics: dict[str, dict[int, float]] = field(default_factory=dict)
    """metric name -> episode -> value."""
    events: list[tuple[int, int, str, str]] = field(default_factory=list)
    """(episode, step, level, text) of every event line."""
    rounds: dict[int, np.ndarray] = field(default_factory=dict)
    """round -> the modules' values of agreement/value."""
    links: dict[int, list[str]] = field(default_factory=dict)
    """episode -> the labels of robot/links (the bytes each link carried)."""


def read(path: Path) -> Readback:
    """The recording at path, through rerun.chunk.RrdReader."""
    require_sdk()
    from rerun.chunk import RrdReader

    out = Readback()
    for chunk in RrdReader(str(path)).stream():
        entity = chunk.entity_path.lstrip("/")
        cols = chunk.to_record_batch().to_pydict()
        if entity == "robot/modules" and "step" in cols and "Boxes2D:centers" in cols:
            for s, e, c, k in zip(cols["step"], cols["episode"], cols["Boxes2D:centers"], cols["Boxes2D:class_ids"]):
                out.frames[int(s)] = (int(e), np.asarray(c), np.asarray(k))
        elif entity.startswith("metrics/") and "episode" in cols:
            series = out.metrics.setdefault(entity.removeprefix("metrics/"), {})
            for e, v in zip(cols["episode"], cols["Scalars:scalars"]):
                series[int(e)] = float(v[0])
        elif entity == "events" and "TextLog:text" in cols:
            for e, s, level, text in zip(cols["episode"], cols["step"], cols["TextLog:level"], cols["TextLog:text"]):
                out.events.append((int(e), int(s), level[0], text[0]))
        elif entity == "robot/links" and "episode" in cols:
            for e, labels in zip(cols["episode"], cols["LineStrips2D:labels"]):
                out.links[int(e)] = list(labels)
        elif entity == "agreement/value" and "round" in cols:
            for r, v in zip(cols["round"], cols["Scalars:scalars"]):
                out.rounds[int(r)] = np.asarray(v, dtype=float)
    out.events.sort()
    return out
