"""A profiling rig for the processes of a zenoh run: thread CPU time of each step of the message path.

Loaded by Python at start-up in every process whose ``PYTHONPATH`` holds
this folder (``dgaps bench profile`` puts it there for the run it
profiles, and sets ``PATH_PROFILE_DIR``). As the modules of the message path
are imported, it wraps their functions (``STEPS``; those a checkout does not
have are left out, so one rig profiles an older checkout too) with a timer
of the main thread's CPU time (``time.thread_time_ns``): each step's own
time, its wrapped callees' taken out, and its calls. On ``SIGUSR1`` a
process writes what it has so far to ``$PATH_PROFILE_DIR/<pid>-<k>.json``
with its command line and its main thread's whole CPU time, so two signals
give a window. Not
part of any run that is not profiled.
"""

import importlib.abc
import importlib.machinery
import json
import os
import signal
import sys
import threading
import time

OUT = os.environ.get("PATH_PROFILE_DIR")
STEPS = {  # module -> (function or Class.method, the step of the path it is)
    "protocol.messages": (("decode", "decode"), ("encode", "encode"), ("sender_error", "open envelope")),
    "protocol.experience": (("encode", "experience codec"), ("_decode", "experience codec"),
                            ("Payload.of", "experience codec")),
    "protocol.envelope": (("Seal.open", "open envelope"), ("Seal.open_from", "open envelope"),
                          ("Seal.seal", "seal envelope")),
    "protocol.wire_count": (("WireCount.sent", "count bytes"), ("WireCount.received", "count bytes"),
                            ("peek", "count bytes")),
    "protocol.transport_zenoh": (("ZenohTransport.recv", "receive (zenoh pull)"),
                                 ("ZenohTransport._delivery", "take the sample"),
                                 ("MessageTransport._delivery", "take the sample"),
                                 ("ZenohTransport.send", "send (zenoh put)"), ("MessageTransport.send", "send (zenoh put)"),
                                 ("ZenohTransport._dispatch", "send (zenoh put)")),
    "module_node.node": (("ModuleNode.handle", "node or core"), ("ModuleNode.poll", "node or core")),
    "module_node.parent": (("LauncherWatch.gone", "launcher poll"),),
    "coordinator.core.coordinator_core": (("CoordinatorCore.handle", "node or core"),),
    "coordinator.core.zenoh_coordinator": (("ZenohCoordinator._carry_out", "carry out effects"),),
}
_own: dict[str, list[int]] = {}  # step -> [own ns, calls], the main thread's only
_stack: list[list[int]] = []  # the wrapped calls in progress: [start ns, ns spent in wrapped callees]
_dumps = [0]


def _wrap(fn, step: str):
    clock, main = time.thread_time_ns, threading.main_thread

    def timed(*args, **kwargs):
        if threading.current_thread() is not main():
            return fn(*args, **kwargs)
        frame = [clock(), 0]
        _stack.append(frame)
        try:
            return fn(*args, **kwargs)
        finally:
            spent = clock() - frame[0]
            _stack.pop()
            if _stack:
                _stack[-1][1] += spent
            tally = _own.setdefault(step, [0, 0])
            tally[0] += spent - frame[1]
            tally[1] += 1

    timed.__wrapped__ = fn
    for name in ("__name__", "__qualname__", "__doc__"):
        setattr(timed, name, getattr(fn, name, None))
    return timed


def _patch(module) -> None:
    for path, step in STEPS.get(module.__name__, ()):
        owner_name, _, attr = path.rpartition(".")
        owner = getattr(module, owner_name, None) if owner_name else module
        if owner is not None and attr in vars(owner):  # its own, not one it inherits (that one is wrapped once)
            setattr(owner, attr, _wrap(getattr(owner, attr), step))


class _Finder(importlib.abc.MetaPathFinder):
    """Patches a module of STEPS as soon as it has run, before anything imports its names."""

    def find_spec(self, name, path, target=None):
        if name not in STEPS:
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is None or spec.loader is None:
            return spec
        run = spec.loader.exec_module

        def exec_module(module):
            run(module)
            _patch(module)

        spec.loader.exec_module = exec_module
        return spec


def _dump(signum, frame) -> None:
    _dumps[0] += 1
    with open("/proc/self/cmdline", "rb") as f:  # a forked module's is its own (setproctitle), not sys.argv
        argv = f.read().replace(b"\0", b" ").decode(errors="replace").split()
    doc = {"pid": os.getpid(), "argv": argv, "main_thread_ns": time.thread_time_ns(), "steps": _own}
    with open(os.path.join(OUT, f"{os.getpid()}-{_dumps[0]}.json"), "w") as f:
        json.dump(doc, f)


if OUT:
    sys.meta_path.insert(0, _Finder())
    signal.signal(signal.SIGUSR1, _dump)
