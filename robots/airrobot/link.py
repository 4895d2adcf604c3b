"""The MAVLink link both ends of the AirRobot use (pymavlink): MAVLink 2, addresses checked before anything
opens, message signing with a 32-byte secret key, and a receive loop that counts what it drops.

- Addresses: `udpin:HOST:PORT`, `udpout:HOST:PORT`, `udp:` (= udpin), `udpbcast:`, `tcp:HOST:PORT`,
  `tcpin:HOST:PORT`, or a serial port `DEVICE[,BAUD]` (pyserial). One that cannot be parsed or resolved,
  or a serial port that does not exist, is a BadInputError at once.
- Signing (MAVLink 2 message signing as pymavlink implements it): a signed link signs what it sends and
  accepts only messages signed with its key whose timestamps move forward per (link id, system,
  component) stream, so a replayed packet is dropped; RADIO_STATUS, which radios inject unsigned, is the
  one message let through unsigned, as the MAVLink signing specification allows. The key file holds
  the 32 raw bytes; MAVProxy's `signing setup PASSPHRASE` uses SHA-256 of the passphrase, which
  `write_key(path, passphrase)` writes.
- Receiving on UDP parses each datagram on its own (a MAVLink packet never spans two datagrams), so a
  truncated packet cannot swallow the next good one; each datagram that held anything but whole, valid
  messages counts once in `Counts.bad`, each message dropped for its signature in `Counts.rejected`.
"""

from __future__ import annotations

import hashlib
import os
import secrets
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dlrobo.errors import BadInputError
from dlrobo.files import atomic_write_bytes

KEY_BYTES = 32
RADIO_STATUS = 109
UNSIGNED_BY_DESIGN = frozenset({RADIO_STATUS})
_EPOCH_2015 = 1420070400  # MAVLink signing timestamps count 10 us units from 2015-01-01
NETWORK = ("udpin", "udpout", "udp", "udpbcast", "tcp", "tcpin")
OUTGOING = ("udpout", "udpbcast", "tcp")  # these need a real port to reach
FORMS = "udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or a serial port DEVICE[,BAUD]"


def check_address(address: str) -> None:
    """Refuse at once an address pymavlink could not use (exit 2), before any socket or port opens."""
    if not address or address != address.strip():
        raise BadInputError(f"cannot parse the MAVLink address {address!r}; expected {FORMS}")
    prefix, _, rest = address.partition(":")
    if prefix in NETWORK:
        host, _, port = rest.rpartition(":")
        if not host or not port.isdigit() or not 0 <= int(port) <= 65535 or (int(port) == 0 and prefix in OUTGOING):
            raise BadInputError(f"cannot parse the MAVLink address {address!r}; expected {FORMS}")
        try:
            socket.getaddrinfo(host, int(port), socket.AF_INET)
        except (OSError, UnicodeError) as exc:
            raise BadInputError(f"cannot resolve the host {host!r} of the MAVLink address {address!r}: {exc}") from None
        return
    device, _, baud = address.partition(",")
    if ":" in device and not os.path.exists(device):  # an unknown scheme, not a port name
        raise BadInputError(f"cannot parse the MAVLink address {address!r}; expected {FORMS}")
    if baud and not baud.isdigit():
        raise BadInputError(f"bad baud rate {baud!r} in the MAVLink address {address!r}")
    if not os.path.exists(device):
        raise BadInputError(f"no serial port {device!r} (MAVLink address {address!r}); expected {FORMS}")


def connect(address: str, system: int, component: int) -> Any:
    """A MAVLink 2 pymavlink connection to a checked address; failing to open it is a BadInputError."""
    check_address(address)
    os.environ["MAVLINK20"] = "1"  # pymavlink picks the wire protocol from this (MAVProxy sets it too)
    from pymavlink import mavutil  # noqa: PLC0415

    device, _, baud = address.partition(",")
    kwargs = {"baud": int(baud)} if baud else {}
    try:
        link = mavutil.mavlink_connection(device if baud else address, source_system=system,
                                          source_component=component, dialect="ardupilotmega", **kwargs)  # fmt: skip
    except (OSError, ValueError) as exc:  # pyserial's SerialException is an OSError
        raise BadInputError(f"cannot open the MAVLink address {address!r}: {exc}") from None
    return link


# -- signing --------------------------------------------------------------------------------------------
def read_key(path: str | os.PathLike[str]) -> bytes:
    """The 32-byte secret key in a file; a missing, unreadable or wrong-sized file is one clear line."""
    path = Path(path)
    try:
        key = path.read_bytes()
    except FileNotFoundError:
        raise BadInputError(f"signing key {path}: no such file") from None
    except OSError as exc:
        raise BadInputError(f"signing key {path}: cannot read it ({exc.strerror or exc})") from None
    if len(key) != KEY_BYTES:
        raise BadInputError(f"signing key {path}: {len(key)} bytes, a MAVLink 2 key is {KEY_BYTES} raw bytes")
    if not any(key):
        raise BadInputError(f"signing key {path}: all zero, which MAVLink reads as signing disabled")
    return key


def write_key(path: str | os.PathLike[str], passphrase: str | None = None) -> Path:
    """Write a new key (32 random bytes, or SHA-256 of a passphrase as MAVProxy derives it), mode 0600."""
    key = secrets.token_bytes(KEY_BYTES) if passphrase is None else hashlib.sha256(passphrase.encode()).digest()
    return atomic_write_bytes(path, key, mode=0o600)


def timestamp_now() -> int:
    """A signing timestamp for the present (10 us units since 2015-01-01 UTC)."""
    return int((max(time.time(), _EPOCH_2015) - _EPOCH_2015) * 100_000)


def sign(link: Any, key: bytes, link_id: int = 0, initial_timestamp: int | None = None) -> None:
    """Sign everything `link` sends with `key`; accept only messages signed with it (and RADIO_STATUS)."""
    link.setup_signing(key, sign_outgoing=True, link_id=link_id,
                       allow_unsigned_callback=lambda _mav, msg_id: msg_id in UNSIGNED_BY_DESIGN,
                       initial_timestamp=max(timestamp_now(), initial_timestamp or 0))  # fmt: skip


def keep_time(link: Any) -> None:
    """Move a signed link's timestamp up to the clock (pymavlink only counts it up per message sent)."""
    signing = link.mav.signing
    if signing.secret_key is not None:
        signing.timestamp = max(signing.timestamp, timestamp_now())


# -- receiving ------------------------------------------------------------------------------------------
@dataclass
class Counts:
    """What a receiving end dropped: `bad` datagrams (or stream chunks) that held corrupt, truncated or
    unknown packets, `rejected` messages dropped for a missing, wrong or replayed signature."""

    datagrams: int = 0
    bad: int = 0
    rejected: int = 0


def drain(link: Any, handle: Callable[[Any], None], counts: Counts, limit: int = 10_000) -> None:
    """Read everything waiting on `link` (at most `limit` reads), pass each valid message to `handle`."""
    from pymavlink import mavutil  # noqa: PLC0415

    per_datagram = isinstance(link, mavutil.mavudp)
    mav = link.mav
    for _ in range(limit):
        data = link.recv(4096)
        if not data:
            return
        counts.datagrams += 1
        bad = False
        for msg in mav.parse_buffer(data) or ():
            kind = msg.get_type()
            if kind == "BAD_DATA":
                if "signature" in getattr(msg, "reason", ""):
                    counts.rejected += 1
                else:
                    bad = True
            elif kind.startswith("UNKNOWN"):
                bad = True
            else:
                link.post_message(msg)
                handle(msg)
        if per_datagram and mav.buf_len() > 0:  # a truncated packet: drop it with its datagram
            mav.buf, mav.buf_index = bytearray(), 0  # the parser's initial state
            mav.expected_length = mavutil.mavlink.HEADER_LEN_V1 + 2
            bad = True
        counts.bad += bad
