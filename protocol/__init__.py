"""The one place that knows bytes: messages, experience codecs (sans-IO).

Core objects: ``protocol.messages`` (message dataclasses, ``encode``,
``decode``), ``protocol.experience`` (experience codecs) and the two error
kinds re-exported here, ``ProtocolError`` (a peer sent something bad) and
``MisuseError`` (our own code asked for something invalid). Submodules are
imported explicitly so that importing the package stays cheap.
"""

from protocol.errors import MAX_PAYLOAD, MisuseError, ProtocolError

__all__ = ["MAX_PAYLOAD", "MisuseError", "ProtocolError"]
