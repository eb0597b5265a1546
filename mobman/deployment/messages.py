"""The wire format of the deployed team: one versioned binary frame per message.

A frame is a fixed header, a JSON block and the float64 arrays the JSON block names:

```text
offset  size  field
0       2     magic b"MM"
2       1     schema version (``SCHEMA_VERSION``); a frame of another version is refused
3       1     kind (``KINDS``)
4       8     seq: the sender's sequence number (uint64; the control step for state,
              reference and command frames)
12      8     t: the simulated time of the content [s] (float64)
20      8     sent_ns: the sender's wall clock when it sent the frame [ns since the epoch]
28      8     deliver_t: the simulated time from which the content may be used [s]
              (``t`` plus the link's added latency; see :mod:`mobman.deployment.network`)
36      4     length of the JSON block (uint32)
40      ...   JSON (UTF-8): {"sender": str, "fields": {name: scalar or string},
              "arrays": [[name, length], ...]}
...     ...   the arrays, float64 little-endian, in the order of "arrays"
```

All integers little-endian. Keys (Zenoh key expressions) are ``<prefix>/<kind>`` or
``<prefix>/<kind>/<node>`` (:func:`key`); the prefix is ``deployment.key_prefix``.

The kinds and what they carry (docs/deployment.md lists every field):

- ``state`` (plant -> formation, robot nodes; seq = control step): ``q<i>``, ``v<i>`` per robot,
  ``ranges<i>``, ``angles<i>`` and ``laser<i>`` (``LASER``) for robots with a laser,
  ``clearance`` and ``filter_held`` of the previous step; field ``stop``: a team stop the plant
  relays ("" while none).
- ``reference`` (formation -> robot nodes, plant): ``x``, ``x_d``, ``x_d_dot`` (the first
  prism's only when the later prisms' controllers run on their robots' nodes), ``r``, ``r_d``,
  ``r_d_dot``, ``r_tilde`` (3n each, eq. 5-7); the governor's state and the formation-error
  check of the envelope supervisor as fields.
- ``command`` (robot node -> plant): per hosted robot ``v_ref<i>``, ``v_c<i>``, ``chi_hat<i>``,
  its diagnostics ``diag<i>`` (``DIAGNOSTICS``) and, for a later robot whose prism's controller
  runs here, ``x_d<i>``, ``x_d_dot<i>``; the node's safety filter and envelope state as fields.
- ``heartbeat`` (every node, on wall time): fields ``node``, ``period_s``.
- ``report`` (every node, at the end): the node's counters (JSON fields).
- ``control`` (plant -> every node): field ``command`` = ``"end"``.
"""

from __future__ import annotations

import json
import math
import re
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mobman.errors import MobmanError
from mobman.experiments.scenario_schema import KEY_PREFIX_PATTERN

__all__ = ["DIAGNOSTICS", "KINDS", "LASER", "SCHEMA_VERSION", "Message", "MessageError",
           "check_prefix", "decode", "encode", "key"]

#: the version of the frame layout and of the kinds' fields; bumped on any change
SCHEMA_VERSION = 2
MAGIC = b"MM"
#: kind name -> code in the header
KINDS: dict[str, int] = {"state": 1, "reference": 2, "command": 3, "heartbeat": 4,
                         "report": 5, "control": 6}
_KIND_NAMES = {v: k for k, v in KINDS.items()}
#: the entries of a command's ``diag<i>`` array (one robot's diagnostics of the step; flags and
#: counters as 0/1 and whole numbers, ``nearest_*`` NaN when the laser saw nothing)
DIAGNOSTICS = ("clearance", "ratio", "fallback", "fallbacks", "guarded", "guarded_steps",
               "saturated", "saturated_steps", "nonfinite", "at_bound", "held", "nearest_d",
               "nearest_alpha")
#: the entries of a state's ``laser<i>`` array: ``max_range`` [m], ``mount_x``, ``mount_y`` [m]
LASER = ("max_range", "mount_x", "mount_y")
_HEADER = struct.Struct("<2sBBQdqdI")
HEADER_BYTES = _HEADER.size
_F64 = np.dtype("<f8")
_PREFIX = re.compile(KEY_PREFIX_PATTERN)


class MessageError(MobmanError):
    """A frame that is not a mobman message of this schema version, or a bad key prefix."""


@dataclass
class Message:
    """One message (module doc).

    Attributes:
        kind: one of ``KINDS``.
        seq: the sender's sequence number (the control step for state, reference, command).
        t: the simulated time of the content [s].
        sender: the sending node's name.
        fields: scalars and strings (JSON).
        arrays: 1-D float64 arrays by name.
        sent_ns: the sender's wall clock at sending [ns since the epoch] (set by :func:`encode`
            when 0).
        deliver_t: the simulated time from which the content may be used [s] (default ``t``).

    """

    kind: str
    seq: int
    t: float
    sender: str
    fields: dict[str, Any] = field(default_factory=dict)
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    sent_ns: int = 0
    deliver_t: float = math.nan


def check_prefix(prefix: str) -> str:
    """``prefix`` if it is a valid key prefix (segments of letters, digits, ``_``, ``-``
    separated by ``/``: no wildcard), else :class:`MessageError`.
    """
    if not isinstance(prefix, str) or not _PREFIX.match(prefix):
        raise MessageError(f"deployment.key_prefix: {prefix!r} is not a key prefix (segments "
                           "of letters, digits, '_' or '-' separated by '/', no wildcard)")
    return prefix


def key(prefix: str, kind: str, node: str | None = None) -> str:
    """The key expression of a kind of message (``<prefix>/<kind>[/<node>]``)."""
    if kind not in KINDS and kind != "alive":
        raise MessageError(f"unknown message kind {kind!r}; valid: {', '.join(KINDS)}")
    return f"{prefix}/{kind}" if node is None else f"{prefix}/{kind}/{node}"


def encode(msg: Message, sent_ns: int | None = None) -> bytes:
    """The frame of ``msg`` (module doc); ``sent_ns`` overrides ``msg.sent_ns``."""
    code = KINDS.get(msg.kind)
    if code is None:
        raise MessageError(f"unknown message kind {msg.kind!r}; valid: {', '.join(KINDS)}")
    arrays = []
    blobs = []
    for name, a in msg.arrays.items():
        arr = np.asarray(a, dtype=_F64)
        if arr.ndim != 1:
            raise MessageError(f"{msg.kind} message: array {name!r} must be 1-D, got shape "
                               f"{arr.shape}")
        arrays.append([name, arr.shape[0]])
        blobs.append(arr)
    blob = np.concatenate(blobs).tobytes() if blobs else b""
    meta = json.dumps({"sender": msg.sender, "fields": msg.fields, "arrays": arrays},
                      separators=(",", ":"), allow_nan=True).encode("utf-8")
    deliver = msg.t if math.isnan(msg.deliver_t) else msg.deliver_t
    ns = msg.sent_ns if sent_ns is None else sent_ns
    head = _HEADER.pack(MAGIC, SCHEMA_VERSION, code, int(msg.seq), float(msg.t), int(ns),
                        float(deliver), len(meta))
    return b"".join((head, meta, blob))


def decode(frame: bytes | bytearray | memoryview) -> Message:
    """The :class:`Message` of a frame; :class:`MessageError` naming what is wrong."""
    buf = memoryview(frame)
    if len(buf) < HEADER_BYTES:
        raise MessageError(f"frame of {len(buf)} bytes is shorter than the "
                           f"{HEADER_BYTES}-byte header")
    magic, version, code, seq, t, sent_ns, deliver, n_meta = _HEADER.unpack_from(buf, 0)
    if magic != MAGIC:
        raise MessageError(f"not a mobman frame (magic {bytes(magic)!r})")
    if version != SCHEMA_VERSION:
        raise MessageError(f"message schema version {version}, this node speaks version "
                           f"{SCHEMA_VERSION}: run the same mobman version on every node")
    kind = _KIND_NAMES.get(code)
    if kind is None:
        raise MessageError(f"unknown message kind code {code}")
    end = HEADER_BYTES + n_meta
    if len(buf) < end:
        raise MessageError(f"{kind} frame truncated: {len(buf)} bytes, its JSON block ends at "
                           f"{end}")
    try:
        meta = json.loads(bytes(buf[HEADER_BYTES:end]).decode("utf-8"))
        sender, fields, layout = meta["sender"], meta["fields"], meta["arrays"]
    except (ValueError, KeyError, TypeError) as exc:
        raise MessageError(f"{kind} frame: bad JSON block ({exc})") from None
    off = end
    for name, n in layout:
        if not isinstance(n, int) or n < 0:
            raise MessageError(f"{kind} frame: array {name!r} has length {n!r}")
        stop = off + 8 * n
        if stop > len(buf):
            raise MessageError(f"{kind} frame truncated: array {name!r} needs bytes "
                               f"{off}..{stop}, the frame has {len(buf)}")
        off = stop
    if off != len(buf):
        raise MessageError(f"{kind} frame: {len(buf) - off} bytes after the last array")
    # one copy of the whole block (native, writable), every array a view into it
    block = np.frombuffer(buf, dtype=_F64, count=(off - end) // 8, offset=end).astype(float)
    arrays = {}
    off = 0
    for name, n in layout:
        arrays[name] = block[off: off + n]
        off += n
    return Message(kind, seq, t, sender, fields, arrays, sent_ns, deliver)
