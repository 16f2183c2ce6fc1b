"""The observer of a watched zenoh run: a process that subscribes to the run's watch key and logs to Rerun.

Core objects: ``LinkBytes`` (the bytes each face-neighbour link carried in
each episode, counted from the exchange messages' envelopes), ``Observer``
(``take(delivery)``: a delivery in, episodes logged; ``done``), ``add_arguments``
and ``main`` (``python -m coordinator.viz.observer ...``, started by the
launcher when ``dgaps run`` is given ``--rerun`` or ``--rerun-save``).

Why a process of its own and not the coordinator: the coordinator is on
every step's critical path, and the Rerun SDK's logging costs milliseconds
an episode (docs/how-to/watch.md, "What it costs"); here it runs beside the
run, and anywhere the run's zenoh network reaches (through the routers of a
run over several hosts). It subscribes to ``Keys.watched``: the
coordinator's ``protocol.telemetry`` messages on the watch key and every
exchange message, whose envelope says its sender and whose key its
receivers; the body says its episode. It opens every envelope with the run
key (``DGAPS_RUN_KEY``), so it takes nothing a stranger put. It ends at the
coordinator's ``RunEnd``, or ``DRAIN`` seconds after the coordinator's
liveliness token went and nothing more came (the token's going is seen
before messages still queued), or when its launcher goes.
"""

import argparse
import logging
import re
import sys
import time
from collections import defaultdict
from pathlib import Path

from coordinator.viz.recording import MissingSdk, Recording, Target, ViewerUnreachable
from module_node.parent import CHECK_EVERY, LauncherWatch, exit_on_sigterm
from protocol import messages as m
from protocol import telemetry
from protocol.envelope import Seal, run_key
from protocol.identity import identity_from
from protocol.errors import ProtocolError
from protocol.keys import Keys, check_run_id
from protocol.transport_zenoh import Delivery, Presence, ZenohOptions, ZenohTransport

log = logging.getLogger("dgaps.observer")

OBSERVER_ID = -2
"""The observer's sender id in its Seal (it never sends; -1 is the coordinator's)."""
READY = b"watching"
"""The observer's one line on stdout, once it is subscribed (the launcher starts the modules then)."""
DRAIN = 2.0
"""Seconds of silence after the coordinator's token went before the observer stops taking its messages."""
LOGGING_CPU = "logging CPU"
"""The words before the CPU milliseconds an episode's logging took, in the observer's last log line."""
_RECEIVERS = re.compile(r"/mod/((?:\d+/)+)x$")


class LinkBytes:
    """Bytes per (episode, link i < j): an exchange message of i to j counts its envelope's bytes on link (i, j)."""

    def __init__(self):
        self.links: dict[int, dict[tuple[int, int], int]] = defaultdict(lambda: defaultdict(int))

    def count(self, key: str, body: bytes, size: int) -> None:
        found = _RECEIVERS.search(key)
        if found is None:
            return
        try:
            msg = m.decode(body)
        except ProtocolError:
            return
        sender = getattr(msg, "sender", None)
        if sender is None or sender < 0 or not hasattr(msg, "episode"):
            return
        for j in map(int, found.group(1).strip("/").split("/")):
            if j != sender:
                self.links[msg.episode][(min(sender, j), max(sender, j))] += size

    def take(self, episode: int) -> dict[tuple[int, int], int]:
        """The counts of an episode (removed), and of every episode before it."""
        for e in [e for e in self.links if e < episode]:
            del self.links[e]
        return dict(self.links.pop(episode, {}))


class Observer:
    """Turns the deliveries of a watched run into a recording."""

    def __init__(self, keys: Keys, recording: Recording):
        self.keys = keys
        self.recording = recording
        self.bytes = LinkBytes()
        self.episodes = 0
        self.ending = False
        """The coordinator's token went: what it sent before is taken until nothing more comes."""
        self.logging_s = 0.0
        """CPU seconds spent logging to Rerun (what the coordinator would spend, if it logged itself)."""
        self.done = False

    def take(self, delivery) -> None:
        if isinstance(delivery, Presence):
            if delivery.key == self.keys.coordinator_token and not delivery.alive:
                self.ending = True
            return
        if delivery is None and self.ending:
            log.warning("the coordinator went away after %d episode(s)", self.episodes)
            self.done = True
            return
        if not isinstance(delivery, Delivery):
            return
        if delivery.key != self.keys.watch:
            self.bytes.count(delivery.key, delivery.payload, len(delivery.payload))
            return
        try:
            item = telemetry.decode(delivery.payload)
        except ProtocolError as exc:
            log.warning("rejected a watch message: %s", exc)
            return
        if isinstance(item, telemetry.RunEnd):
            self.done = True
            return
        t0 = time.process_time()
        self.recording.episode(item, self.bytes.take(item.episode))
        self.logging_s += time.process_time() - t0
        self.episodes += 1


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--run-id", required=True, help="the run's id")
    p.add_argument("--modules", type=int, required=True, metavar="N", help="the robot's modules")
    p.add_argument("--no-ground", action="store_true", help="the scenario has no ground")
    p.add_argument("--connect", action="append", default=[], metavar="ENDPOINT", help="zenoh endpoint to connect to; repeatable")
    p.add_argument("--zenoh-config", metavar="FILE", help="zenoh JSON5 config file to start from")
    p.add_argument("--viewer", metavar="ADDRESS", help='"spawn", or a Rerun viewer\'s address')
    p.add_argument("--save", type=Path, metavar="FILE.rrd", help="write the recording to this file")
    p.add_argument("--identity", type=Path, metavar="DIR",
                   help="a signed run's key files (protocol.identity): take only what its sender signed")


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m coordinator.viz.observer",
                                description="Log a watched dgaps run over zenoh to the Rerun viewer or a file.")
    add_arguments(p)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="%(asctime)s observer: %(message)s")
    exit_on_sigterm()
    try:
        keys = Keys(check_run_id(args.run_id))
        target = Target(viewer=args.viewer, save=args.save)
        recording = Recording(target, args.run_id, args.modules, ground=not args.no_ground)
    except (ValueError, MissingSdk) as exc:
        log.error("%s", exc)
        return 2
    key, _ = run_key(args.run_id)
    try:
        identity = identity_from(args.identity, None)
    except ValueError as exc:
        log.error("--identity: %s", exc)
        return 2
    options = ZenohOptions(config_file=args.zenoh_config, connect=tuple(args.connect))
    observer = Observer(keys, recording)
    launcher = LauncherWatch()
    try:
        with ZenohTransport(options, keys.watched, watch=keys.coordinator_token,
                            seal=Seal(args.run_id, key, sender=OBSERVER_ID, identity=identity)) as transport:
            log.info("watching run %s", args.run_id)
            print(READY.decode(), flush=True)
            while not observer.done:
                if launcher.gone():
                    log.error("the launcher went away")
                    return 1
                observer.take(transport.recv(DRAIN if observer.ending else CHECK_EVERY))
    except ConnectionError as exc:
        log.error("%s", exc)
        return 2
    finally:
        try:
            recording.close()
        except ViewerUnreachable as exc:
            log.warning("%s", exc)  # the run itself is whole: it is no failure of the run
    log.info("recorded %d episode(s); %s %.3f ms an episode", observer.episodes, LOGGING_CPU,
             1e3 * observer.logging_s / max(1, observer.episodes))
    return 0


if __name__ == "__main__":
    sys.exit(main())
