"""``dgaps bench sign``: what signing costs per message, sealing and opening, with and without an identity.

Core objects: ``bench_signing`` (the table and its figures) and ``bodies``
(the messages timed).

Three messages as a run sends them: an ``Act`` (the smallest, one per
module and step), a ``RewardShare`` (one per neighbour and round in
agree-end) and an ``ExperienceShare`` with an averaged table (agree-rc's,
the largest). Each is sealed by one ``protocol.envelope.Seal`` and opened by
another, first with the run key's tag alone and then with an identity
(``protocol.identity``: an Ed25519 signature made by the sender, checked by
the receiver); CPU microseconds per seal and per open (process time, the
median of ``BATCHES`` batches), the bytes the envelope adds, and the ratio
signed / unsigned. Numbers, not assertions: run it on a quiet machine and
compare rows of one run.
"""

import statistics
import time
from collections.abc import Callable

BATCHES = 7
"""Timed batches per figure; the median is reported."""
KEY = "dgaps/bench/mod/2/x"


def bodies() -> dict[str, bytes]:
    """name -> the encoded message timed."""
    from coordinator.bench.codec import samples
    from module_node.exchange import EXPERIENCE_SCHEME
    from protocol import messages as m
    from protocol.experience import Payload

    _, averaged = samples()
    return {
        "Act": m.encode(m.Act(episode=120, step=7, module=3, action=4)),
        "RewardShare": m.encode(m.RewardShare(episode=120, round=17, sender=3, value=0.4375)),
        "ExperienceShare (averaged)": m.encode(m.ExperienceShare(
            episode=120, round=17, sender=3, reward=0.4375,
            experience=Payload.of(averaged, EXPERIENCE_SCHEME))),
    }


def _per_call(fn: Callable[[], object], calls: int) -> float:
    """Median CPU microseconds per call of fn over BATCHES batches of calls."""
    times = []
    for _ in range(BATCHES):
        t0 = time.process_time()
        for _ in range(calls):
            fn()
        times.append((time.process_time() - t0) / calls * 1e6)
    return statistics.median(times)


def _pair(identities):
    import secrets

    from protocol.envelope import Seal

    key = secrets.token_bytes(32)
    sender = Seal("bench", key, sender=3, identity=None if identities is None else identities[3])
    receiver = Seal("bench", key, sender=2, identity=None if identities is None else identities[2])
    return sender, receiver


def bench_signing(messages: int = 2000, say: Callable[[str], None] = print) -> dict:
    """The table, a line per message kind and mode; the figures as a dict."""
    from protocol.identity import Identity, new_keys, public_of

    private = new_keys([2, 3])
    public = public_of(private)
    identities = {s: Identity(k, public) for s, k in private.items()}
    say(f"{'message':<28}{'body B':>8}{'mode':>10}{'added B':>9}{'seal us':>10}{'open us':>10}{'seal+open':>11}"
        f"{'x unsigned':>12}")
    figures = {}
    for name, body in bodies().items():
        row = {}
        for mode, ids in (("unsigned", None), ("signed", identities)):
            sender, receiver = _pair(ids)
            sealed = [sender.seal(body, KEY) for _ in range(messages * BATCHES)]
            it = iter(sealed)
            seal_us = _per_call(lambda: sender.seal(body, KEY), messages)
            open_us = _per_call(lambda: receiver.open(next(it), KEY), messages)  # each envelope once: fresh
            row[mode] = {"body_bytes": len(body), "added_bytes": len(sealed[0]) - len(body), "seal_us": seal_us,
                         "open_us": open_us}
        base = row["unsigned"]["seal_us"] + row["unsigned"]["open_us"]
        for mode, f in row.items():
            both = f["seal_us"] + f["open_us"]
            say(f"{name:<28}{f['body_bytes']:>8}{mode:>10}{f['added_bytes']:>9}{f['seal_us']:>10.1f}"
                f"{f['open_us']:>10.1f}{both:>11.1f}{both / base:>12.1f}")
        figures[name] = row
    return {"messages": messages, "batches": BATCHES, "rows": figures}
