"""Per-process identity: each process of a run signs what it sends with its own Ed25519 key.

Core objects: ``Identity`` (one process's: its private key, if it sends,
and every sender's public key; ``sign(data)`` and ``verify(sender, data,
signature)``), ``new_keys`` (a fresh key pair per sender, the launcher's),
``write_keys``, ``read_identity`` and ``identity_from`` (the files that
hand them out, and a process's identity from its ``--identity DIR``),
``SIGNATURE_BYTES``.

Why: every process of a run holds the run key (``protocol.envelope``), so
the MAC proves only that a process of the run sealed a message, not which
one: a module could seal a share in any other module's name. With an
identity each sender signs with a key only it holds, and a receiver checks
the signature against the public key of the sender the envelope claims, so
no process can speak for another.

Files, in a run's identity directory (``IDENTITY_DIR`` under the run
directory): ``<sender>.key``, one per sender (a module's id, -1 the
coordinator), its private key as 64 hex digits, created with mode 0600
(refused when anyone but its owner may read or write it), and
``public.json``, every sender's public key as hex. The launcher writes them
before it starts a process; each process reads its own private key and the
public file. Over several hosts each host agent makes its own modules' keys
and keeps them in its host's run directory (``HOSTS_DIR``); only their
public keys travel (``HostKeys`` to the launcher, every sender's in
``RunKeys`` back).
"""

import json
import os
import stat
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

SIGNATURE_BYTES = 64
"""Bytes of an Ed25519 signature."""
KEY_BYTES = 32
"""Bytes of an Ed25519 private or public key."""
IDENTITY_DIR = "identity"
"""The run directory's folder of key files."""
PUBLIC_FILE = "public.json"
HOSTS_DIR = "host-{host}"
"""Under the identity directory: the folder of host agent {host}'s modules' keys (over several hosts)."""


def _raw_public(key: Ed25519PrivateKey) -> bytes:
    return key.public_key().public_bytes_raw()


class Identity:
    """Sign as one sender (private key, or None for a process that only listens) and verify every sender.

    public: sender id -> its raw 32-byte public key."""

    def __init__(self, private: bytes | None, public: dict[int, bytes]):
        self._private = None if private is None else Ed25519PrivateKey.from_private_bytes(private)
        self._public = {int(s): Ed25519PublicKey.from_public_bytes(k) for s, k in public.items()}

    @property
    def senders(self) -> frozenset[int]:
        return frozenset(self._public)

    def sign(self, data: bytes) -> bytes:
        """data's signature with this process's key (64 bytes)."""
        if self._private is None:
            raise ValueError("this identity only verifies: it holds no private key")
        return self._private.sign(data)

    def verify(self, sender: int, data: bytes, signature: bytes) -> bool:
        """Whether signature is data's, signed by sender's private key (False for a sender with no key)."""
        key = self._public.get(sender)
        if key is None or len(signature) != SIGNATURE_BYTES:
            return False
        try:
            key.verify(bytes(signature), bytes(data))
        except InvalidSignature:
            return False
        return True


def new_keys(senders) -> dict[int, bytes]:
    """A fresh private key (raw 32 bytes) for each sender."""
    return {int(s): Ed25519PrivateKey.generate().private_bytes_raw() for s in senders}


def public_of(private: dict[int, bytes]) -> dict[int, bytes]:
    """Each sender's public key, from its private key."""
    return {s: _raw_public(Ed25519PrivateKey.from_private_bytes(k)) for s, k in private.items()}


def write_keys(directory: Path, private: dict[int, bytes], public: dict[int, bytes] | None = None) -> None:
    """directory/<sender>.key (mode 0600, never over an existing file) for each sender of private, and
    directory/public.json: public (default: private's public keys)."""
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)
    for sender, key in private.items():
        fd = os.open(directory / f"{sender}.key", os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "w") as f:
            f.write(key.hex() + "\n")
    write_public(directory, public_of(private) if public is None else public)


def write_public(directory: Path, public: dict[int, bytes]) -> None:
    """directory/public.json: every sender's public key as hex (replaced whole: a reader never sees half)."""
    from protocol import files  # here: it loads numpy, which dgaps key --help does not need

    table = {str(s): k.hex() for s, k in sorted(public.items())}
    files.atomic_write_bytes(directory / PUBLIC_FILE, (json.dumps(table, indent=1) + "\n").encode())


def _read_private(path: Path) -> bytes:
    try:
        st = os.stat(path)
    except OSError as exc:
        raise ValueError(f"identity key {path}: {exc.strerror}") from None
    if st.st_mode & 0o077:
        raise ValueError(f"identity key {path} may be read or written by others "
                         f"(mode {stat.S_IMODE(st.st_mode):o}); chmod 600 {path}")
    try:
        key = bytes.fromhex(path.read_text().strip())
    except ValueError:
        raise ValueError(f"identity key {path} must be hex digits") from None
    if len(key) != KEY_BYTES:
        raise ValueError(f"identity key {path} must be {KEY_BYTES} bytes ({2 * KEY_BYTES} hex digits), got {len(key)}")
    return key


def read_public(directory: Path) -> dict[int, bytes]:
    """Every sender's public key from directory/public.json; ValueError naming what is wrong."""
    path = directory / PUBLIC_FILE
    try:
        table = json.loads(path.read_text())
        public = {int(s): bytes.fromhex(k) for s, k in table.items()}
    except (OSError, ValueError, AttributeError) as exc:
        raise ValueError(f"public keys {path}: {exc}") from None
    bad = [s for s, k in public.items() if len(k) != KEY_BYTES]
    if bad:
        raise ValueError(f"public keys {path}: sender {bad[0]}'s key is not {KEY_BYTES} bytes")
    return public


def identity_from(directory: Path | None, sender: int | None) -> Identity | None:
    """read_identity(directory, sender), or None when no directory is given (the run is not signed)."""
    return None if directory is None else read_identity(directory, sender)


def read_identity(directory: Path, sender: int | None) -> Identity:
    """The identity of sender (None: one that only verifies) from the key files in directory."""
    public = read_public(directory)
    private = None if sender is None else _read_private(directory / f"{sender}.key")
    if private is not None and public.get(sender) != _raw_public(Ed25519PrivateKey.from_private_bytes(private)):
        raise ValueError(f"identity key {directory / f'{sender}.key'} is not the key public.json gives sender {sender}")
    return Identity(private, public)
