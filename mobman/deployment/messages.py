"""The wire format of the deployed team: one versioned binary frame per message.

A frame is a fixed header, two JSON blocks (the layout: who sent it and which arrays it
carries; the fields) and the float64 arrays the layout names:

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
36      4     length L of the layout block (uint32)
40      4     length F of the fields block (uint32)
44      L     layout, JSON (UTF-8): {"sender": str, "arrays": [[name, length], ...]}
44+L    F     fields, JSON (UTF-8): {name: scalar or string}, padded with spaces so that
              the arrays start at a multiple of 8 bytes
44+L+F  ...   the arrays, float64 little-endian, in the order of "arrays"
```

A sender's layout is the same from one control step to the next (the same robots, the same
arrays), so both ends keep it: the encoder reuses the layout block it wrote for the same
sender and arrays, the decoder the offsets it read from the same layout block, and a frame
costs a JSON block of a few fields, one copy of its arrays out and one copy in (every
decoded array is a view into that copy).

All integers little-endian. Keys (Zenoh key expressions) are ``<prefix>/<kind>`` or
``<prefix>/<kind>/<node>`` (:func:`key`); the prefix is ``deployment.key_prefix``. A frame
sent to a node reads ``<prefix>/<kind>/<the node's name>`` (``formation``; ``robots``: every
robot node), so that each node subscribes to ``<prefix>/*/<its name>`` only.

A bundle carries several frames in one Zenoh sample (the robot nodes' frame of a control
step: the plant's ``state`` and the formation node's ``reference`` frames it relays, so that a
robot node wakes once per step; :func:`bundle`, :func:`unbundle`):

```text
offset  size  field
0       2     magic b"MB"
2       1     schema version
3       1     number m of frames (uint8)
4       4m    each frame's length (uint32)
4+4m    ...   the frames, back to back, each as above
```

The kinds and what they carry (docs/deployment.md lists every field):

- ``state`` (plant -> formation on ``<prefix>/state/formation``, and to the robot nodes in
  the bundle on ``<prefix>/state/robots``; seq = control step): ``q<i>``, ``v<i>`` per robot,
  ``ranges<i>``, ``angles<i>`` and ``laser<i>`` (``LASER``) for robots with a laser,
  ``clearance`` and ``filter_held`` of the previous step; field ``stop``: a team stop the plant
  relays ("" while none).
- ``reference`` (formation -> plant on ``<prefix>/reference``; the plant relays every frame
  to the robot nodes in its next bundle, unchanged): ``x``, ``x_d``, ``x_d_dot`` (the first
  prism's only when the later prisms' controllers run on their robots' nodes), ``r``, ``r_d``,
  ``r_d_dot``, ``r_tilde`` (3n each, eq. 5-7); the governor's state and the formation-error
  check of the envelope supervisor as fields.
- ``command`` (robot node -> plant): per hosted robot ``v_ref<i>``, ``v_c<i>``, ``chi_hat<i>``,
  its diagnostics ``diag<i>`` (``DIAGNOSTICS``) and, for a later robot whose prism's controller
  runs here, ``x_d<i>``, ``x_d_dot<i>``; the node's safety filter and envelope state as fields.
- ``heartbeat`` (every node, on wall time): fields ``node``, ``period_s``.
- ``report`` (every node, at the end): the node's counters (JSON fields).
- ``control`` (plant -> every node, on ``<prefix>/control/formation`` and
  ``<prefix>/control/robots``): field ``command`` = ``"end"``.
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
           "bundle", "check_prefix", "decode", "encode", "key", "unbundle"]

#: the version of the frame layout and of the kinds' fields; bumped on any change
SCHEMA_VERSION = 4
MAGIC = b"MM"
#: a bundle's magic (module doc)
BUNDLE_MAGIC = b"MB"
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
_HEADER = struct.Struct("<2sBBQdqdII")
_BUNDLE = struct.Struct("<2sBB")
HEADER_BYTES = _HEADER.size
_F64 = np.dtype("<f8")
_PREFIX = re.compile(KEY_PREFIX_PATTERN)
#: layouts kept by each end (a team's senders have a handful); cleared when it grows past this
_CACHE_SIZE = 256
_JSON = json.JSONEncoder(separators=(",", ":"), allow_nan=True)
#: (sender, array names, lengths) -> the layout block (the encoder's)
_LAYOUT_OUT: dict[tuple, bytes] = {}
#: layout block -> (sender, [(name, start, stop)], floats in all) (the decoder's)
_LAYOUT_IN: dict[bytes, tuple[str, list[tuple[str, int, int]], int]] = {}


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
    arrs = [np.asarray(a, dtype=_F64) for a in msg.arrays.values()]
    try:
        lengths = tuple([len(a) if a.ndim == 1 else -1 for a in arrs])
    except TypeError:  # len() of a 0-d array
        lengths = (-1,)
    if -1 in lengths:
        for name, arr in zip(msg.arrays, arrs, strict=True):
            if arr.ndim != 1:
                raise MessageError(f"{msg.kind} message: array {name!r} must be 1-D, got "
                                   f"shape {arr.shape}")
    which = (msg.sender, tuple(msg.arrays), lengths)
    layout = _LAYOUT_OUT.get(which)
    if layout is None:
        names = [[name, n] for name, n in zip(which[1], lengths, strict=True)]
        layout = json.dumps({"sender": msg.sender, "arrays": names},
                            separators=(",", ":")).encode("utf-8")
        if len(_LAYOUT_OUT) >= _CACHE_SIZE:
            _LAYOUT_OUT.clear()
        _LAYOUT_OUT[which] = layout
    fields = _JSON.encode(msg.fields).encode("utf-8")
    pad = -(HEADER_BYTES + len(layout) + len(fields)) % 8
    if pad:
        fields += b" " * pad
    deliver = msg.t if math.isnan(msg.deliver_t) else msg.deliver_t
    ns = msg.sent_ns if sent_ns is None else sent_ns
    head = _HEADER.pack(MAGIC, SCHEMA_VERSION, code, int(msg.seq), float(msg.t), int(ns),
                        float(deliver), len(layout), len(fields))
    if not arrs:
        return b"".join((head, layout, fields))
    return b"".join((head, layout, fields, np.concatenate(arrs).data))


def _layout(block: bytes, kind: str) -> tuple[str, list[tuple[str, int, int]], int]:
    """The sender, each array's (name, start, stop) in floats and the floats in all, of a
    layout block (kept: the next frame of the sender has the same one).
    """
    got = _LAYOUT_IN.get(block)
    if got is not None:
        return got
    try:
        meta = json.loads(block.decode("utf-8"))
        sender, layout = meta["sender"], meta["arrays"]
        slices, off = [], 0
        for name, n in layout:
            if not isinstance(n, int) or n < 0:
                raise MessageError(f"{kind} frame: array {name!r} has length {n!r}")
            slices.append((str(name), off, off + n))
            off += n
    except (ValueError, KeyError, TypeError) as exc:
        raise MessageError(f"{kind} frame: bad layout block ({exc})") from None
    if len(_LAYOUT_IN) >= _CACHE_SIZE:
        _LAYOUT_IN.clear()
    got = _LAYOUT_IN[block] = (str(sender), slices, off)
    return got


def decode(frame: bytes | bytearray | memoryview) -> Message:
    """The :class:`Message` of a frame; :class:`MessageError` naming what is wrong."""
    buf = memoryview(frame)
    size = len(buf)
    if size < HEADER_BYTES:
        raise MessageError(f"frame of {size} bytes is shorter than the "
                           f"{HEADER_BYTES}-byte header")
    magic, version, code, seq, t, sent_ns, deliver, n_layout, n_fields = \
        _HEADER.unpack_from(buf, 0)
    if magic != MAGIC:
        raise MessageError(f"not a mobman frame (magic {bytes(magic)!r})")
    if version != SCHEMA_VERSION:
        raise MessageError(f"message schema version {version}, this node speaks version "
                           f"{SCHEMA_VERSION}: run the same mobman version on every node")
    kind = _KIND_NAMES.get(code)
    if kind is None:
        raise MessageError(f"unknown message kind code {code}")
    mid = HEADER_BYTES + n_layout
    end = mid + n_fields
    if size < end:
        raise MessageError(f"{kind} frame truncated: {size} bytes, its JSON blocks end at "
                           f"{end}")
    sender, slices, floats = _layout(bytes(buf[HEADER_BYTES:mid]), kind)
    try:
        fields = json.loads(bytes(buf[mid:end]))
        if not isinstance(fields, dict):
            raise TypeError(f"not an object: {type(fields).__name__}")
    except (ValueError, TypeError) as exc:
        raise MessageError(f"{kind} frame: bad fields block ({exc})") from None
    stop = end + 8 * floats
    if stop != size:
        if stop < size:
            raise MessageError(f"{kind} frame: {size - stop} bytes after the last array")
        for name, a, b in slices:
            if end + 8 * b > size:
                raise MessageError(f"{kind} frame truncated: array {name!r} needs bytes "
                                   f"{end + 8 * a}..{end + 8 * b}, the frame has {size}")
    # one copy of the whole block (native, writable), every array a view into it
    block = np.frombuffer(buf, dtype=_F64, count=floats, offset=end).astype(float)
    arrays = {name: block[a:b] for name, a, b in slices}
    return Message(kind, seq, t, sender, fields, arrays, sent_ns, deliver)


def bundle(frames: list[bytes]) -> bytes:
    """One sample carrying ``frames`` (module doc; at most 255)."""
    if len(frames) > 255:
        raise MessageError(f"a bundle carries at most 255 frames, got {len(frames)}")
    lengths = struct.pack(f"<{len(frames)}I", *[len(f) for f in frames])
    return b"".join((_BUNDLE.pack(BUNDLE_MAGIC, SCHEMA_VERSION, len(frames)), lengths,
                     *frames))


def unbundle(payload: bytes | bytearray | memoryview) -> list[memoryview]:
    """The frames of a bundle (views into ``payload``); :class:`MessageError` naming what
    is wrong.
    """
    buf = memoryview(payload)
    if len(buf) < _BUNDLE.size:
        raise MessageError(f"bundle of {len(buf)} bytes is shorter than its 4-byte header")
    magic, version, m = _BUNDLE.unpack_from(buf, 0)
    if magic != BUNDLE_MAGIC:
        raise MessageError(f"not a mobman bundle (magic {bytes(magic)!r})")
    if version != SCHEMA_VERSION:
        raise MessageError(f"message schema version {version}, this node speaks version "
                           f"{SCHEMA_VERSION}: run the same mobman version on every node")
    off = _BUNDLE.size + 4 * m
    if len(buf) < off:
        raise MessageError(f"bundle of {m} frames truncated in its lengths")
    out = []
    for n in struct.unpack_from(f"<{m}I", buf, _BUNDLE.size):
        if off + n > len(buf):
            raise MessageError(f"bundle truncated: a frame of {n} bytes at {off}, the bundle "
                               f"has {len(buf)}")
        out.append(buf[off:off + n])
        off += n
    if off != len(buf):
        raise MessageError(f"bundle: {len(buf) - off} bytes after the last frame")
    return out
