"""The two error kinds of the protocol layer, and the size limit they guard.

Core objects: ``ProtocolError`` (a peer sent something bad: every decoder
raises exactly this and nothing else), ``MisuseError`` (our own code asked for
something invalid, e.g. encoding a message with an out-of-range field) and
``MAX_PAYLOAD``, the largest message or experience payload either side accepts.

Both are ``ValueError`` subclasses so callers that only care about "bad value"
can catch one type, while a node's receive loop catches ``ProtocolError``
alone: it counts and logs the reason and carries on, whereas a
``MisuseError`` is a bug and should surface.
"""

MAX_PAYLOAD = 1 << 20  # 1 MiB: bounds every decode before any allocation


class ProtocolError(ValueError):
    """Received bytes are not a valid message or experience payload.

    ``reason``: a short name of why, for a receiver's counters (the envelope's
    and the node's reasons), or None."""

    def __init__(self, text: str, reason: str | None = None):
        super().__init__(text)
        self.reason = reason


class MisuseError(ValueError):
    """Our own code asked the protocol layer for something invalid."""
