"""MAVLink 2 signing keys: the key file, and making one.

The file holds a *passphrase* — one line of printable ASCII without spaces — and the 32-byte
signing key is its SHA-256, which is how MAVProxy (``signing key PASSPHRASE``) and
QGroundControl (its signing-key setting; from its source, not verified here) turn what an
operator types into a key. So the same file configures the robot and, pasted, the ground
station. :func:`make_key_file` writes 32 random bytes as 64 hex characters (256 bits).

The file is refused when anyone but its owner may read or write it (mode wider than 0600),
when it is not a regular file, or when its content is not such a passphrase.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import stat
from pathlib import Path

from facadebot.errors import InputError

MIN_PASSPHRASE = 16
MAX_PASSPHRASE = 256


def passphrase_key(passphrase: str) -> bytes:
    """The 32-byte key of a passphrase: SHA-256 of its ASCII bytes (MAVProxy's rule)."""
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def read_key_file(path: Path) -> bytes:
    """The signing key in ``path``; :class:`InputError` naming the file and the problem."""
    try:
        st = path.stat()
    except OSError as err:
        raise InputError(f"{path}: cannot read the signing key: {err.strerror or err}") from err
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{path}: the signing key must be a regular file")
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        raise InputError(
            f"{path}: the signing key's permissions {mode:04o} are wider than 0600 "
            f"(others could read or replace it): run chmod 600 {path}"
        )
    try:
        raw = path.read_bytes()
    except OSError as err:
        raise InputError(f"{path}: cannot read the signing key: {err.strerror or err}") from err
    text = raw.removesuffix(b"\n").removesuffix(b"\r")
    if not all(0x21 <= b <= 0x7E for b in text):
        raise InputError(
            f"{path}: the signing key must be one line of printable ASCII without spaces "
            "(a passphrase, as `facadebot gcs keygen` writes)"
        )
    if not MIN_PASSPHRASE <= len(text) <= MAX_PASSPHRASE:
        raise InputError(
            f"{path}: the signing passphrase must be {MIN_PASSPHRASE}–{MAX_PASSPHRASE} "
            f"characters (got {len(text)})"
        )
    return passphrase_key(text.decode("ascii"))


def make_key_file(path: Path, *, force: bool = False) -> None:
    """Write a new random passphrase (32 random bytes as hex) to ``path``, mode 0600.

    An existing file is kept unless ``force``: replacing a key locks out every ground station
    configured with the old one.
    """
    passphrase = secrets.token_bytes(32).hex()
    flags = os.O_WRONLY | os.O_CREAT | os.O_TRUNC | (0 if force else os.O_EXCL)
    if force and path.exists():
        try:
            path.chmod(0o600)  # never write the new secret into a readable file
        except OSError as err:
            raise InputError(f"{path}: cannot replace the key: {err.strerror or err}") from err
    try:
        fd = os.open(path, flags, 0o600)
    except FileExistsError as err:
        raise InputError(f"{path}: exists; pass --force to replace the key") from err
    except OSError as err:
        raise InputError(f"{path}: cannot write the key: {err.strerror or err}") from err
    with os.fdopen(fd, "w", encoding="ascii") as out:
        out.write(passphrase + "\n")
    # O_CREAT's mode is masked by the umask; an existing file kept its own: set it exactly.
    path.chmod(0o600)
