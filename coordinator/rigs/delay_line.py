"""A delay line between two hosts: a TCP relay that holds every byte back by a fixed latency, each way.

Core objects: ``DelayLine`` (``serve`` accepts connections on one address
and relays each to a target, both directions through a
``protocol.impairment.Impairment`` with only ``latency_ms``) and ``main``
(``python -m coordinator.rigs.delay_line --listen HOST:PORT --to
HOST:PORT --latency-ms MS``; prints ``relaying`` once it listens, stops on
SIGTERM).

This kernel has no ``tc netem``, so ``dgaps bench hosts`` puts one of these
on each host link instead: a host's router connects to the delay line,
which connects to the coordinator host's router. Chunks are delayed, never
dropped or reordered (a byte stream must stay whole); a chunk read at time
t goes out at t + latency, so a message crossing the link arrives about
``latency_ms`` later than it would, plus the relay's own small cost (it also
runs at latency 0, so rows of one benchmark compare like with like).
"""

import argparse
import asyncio
import signal
import sys

import numpy as np

from protocol.impairment import Impairment

CHUNK = 65536


async def _pump(reader: asyncio.StreamReader, writer: asyncio.StreamWriter, latency_ms: float) -> None:
    """Copy reader to writer, every chunk held back by latency_ms; ends when either side closes."""
    loop = asyncio.get_running_loop()
    line = Impairment(np.random.default_rng(0), latency_ms=latency_ms)  # latency only: the draws decide nothing
    more = asyncio.Event()
    done = False

    async def read():
        nonlocal done
        try:
            while data := await reader.read(CHUNK):
                line.send(data, loop.time())
                more.set()
        finally:
            done = True
            more.set()

    reading = asyncio.create_task(read())
    try:
        while True:
            for data in line.due(loop.time()):
                writer.write(data)
            await writer.drain()
            at = line.next_due()
            if at is None:
                if done:
                    return
                more.clear()
                await more.wait()
            else:
                await asyncio.sleep(max(0.0, at - loop.time()))
    finally:
        reading.cancel()
        writer.close()


class DelayLine:
    """Relay connections on (host, port) to target, latency_ms each way."""

    def __init__(self, listen: tuple[str, int], target: tuple[str, int], latency_ms: float):
        if latency_ms < 0:
            raise ValueError(f"latency {latency_ms} ms is negative")
        self.listen, self.target, self.latency_ms = listen, target, latency_ms

    async def _relay(self, reader, writer) -> None:
        try:
            up_reader, up_writer = await asyncio.open_connection(*self.target)
        except OSError:
            writer.close()
            return
        try:
            await asyncio.gather(_pump(reader, up_writer, self.latency_ms), _pump(up_reader, writer, self.latency_ms),
                                 return_exceptions=True)
        except asyncio.CancelledError:
            pass  # the line is stopping: its connections end with it

    async def serve(self, ready=None) -> None:
        server = await asyncio.start_server(self._relay, *self.listen)
        if ready is not None:
            ready()
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, stop.set)
        async with server:
            await stop.wait()


def _address(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit():
        raise argparse.ArgumentTypeError(f"{text!r} is not HOST:PORT")
    return host, int(port)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m coordinator.rigs.delay_line", description=__doc__.splitlines()[0])
    p.add_argument("--listen", type=_address, required=True, metavar="HOST:PORT")
    p.add_argument("--to", type=_address, required=True, metavar="HOST:PORT")
    p.add_argument("--latency-ms", type=float, required=True, metavar="MS", help="one-way delay of every byte")
    args = p.parse_args(argv)
    try:
        line = DelayLine(args.listen, args.to, args.latency_ms)
    except ValueError as exc:
        p.error(str(exc))
    asyncio.run(line.serve(lambda: print("relaying", flush=True)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
