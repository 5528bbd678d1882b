"""The one strict msgpack codec of the wire protocol: the envelope, the message registry, and
the checks every decoded message passes. The messages themselves are `qlacs_kernel.protocol`.

Every message travels in one envelope, followed (in a signed mission) by its signature::

    {"v": 2, "t": "<tag>", "from": "<sender id>", "i": <incarnation>, "seq": <int>,
     "ts": <unix seconds>, "b": {...}} <signature bytes>

What is signed and how it is checked is `qlacs_kernel.auth`.
"""


from __future__ import annotations

import math
import time
import types
import typing
from dataclasses import MISSING, dataclass, field, fields
from itertools import chain
from typing import Any, ClassVar, Union

import msgpack

from qlacs_kernel.errors import ProtocolError

VERSION = 2
#: Largest payload accepted for most messages; plans, snapshots and reports may be larger.
MAX_PAYLOAD = 1 << 20
MAX_LARGE_PAYLOAD = 32 << 20

_REGISTRY: dict[str, type[Message]] = {}


class Message:
    """Base of all messages; subclasses register their tag with `@message("tag")`."""

    TAG: ClassVar[str] = ""
    LARGE: ClassVar[bool] = False
    #: Superseded by the sender's next one, or sent again until it is answered: a congested
    #: link may drop it (`effects.Put.latest`) rather than hold up everything behind it.
    DROPPABLE: ClassVar[bool] = False


def message(tag: str, *, large: bool = False, droppable: bool = False):
    """Class decorator: freeze, slot and register a message type under `tag`."""

    def wrap(cls):
        assert tag not in _REGISTRY, f"message tag {tag!r} is registered twice"
        cls = dataclass(frozen=True, slots=True, kw_only=True)(cls)
        cls.TAG = tag
        cls.LARGE = large
        cls.DROPPABLE = droppable
        _REGISTRY[tag] = cls
        return cls

    return wrap



@dataclass(slots=True)
class Encoder:
    """Stamps envelopes for one sender with its incarnation and a growing sequence number;
    `sign(key, tag, envelope bytes)` gives the signature that follows them (none: unsigned)."""

    sender: str
    seq: int = field(default=0)
    incarnation: int = 0
    sign: typing.Callable[[str, str, bytes], bytes] | None = None

    def encode(self, msg: Message, ts: float | None = None, key: str = "") -> bytes:
        """One envelope for `key` (what the signature covers), stamped `ts` (unix seconds; a
        sans-IO core passes its own wall time, None reads the clock)."""
        self.seq += 1
        env = {"v": VERSION, "t": msg.TAG, "from": self.sender, "i": self.incarnation,
               "seq": self.seq, "ts": time.time() if ts is None else ts, "b": _body(msg)}
        raw = msgpack.packb(env, use_bin_type=True)
        return raw + self.sign(key, msg.TAG, raw) if self.sign is not None else raw


@dataclass(frozen=True, slots=True)
class Envelope:
    sender: str
    seq: int
    ts: float
    msg: Message
    incarnation: int = 0
    signed: bytes = b""  # the envelope's own bytes, which the signature covers
    signature: bytes = b""  # what followed them (empty: unsigned)


#: Field metadata of an optional field added to a message later: left out of the body while
#: it holds None (its default), so messages that do not use it keep their bytes (and the
#: simulator's hashes), and a reader without it is not sent a field it does not know.
OMIT_NONE = {"omit_none": True}


def _body(msg: Message) -> dict[str, Any]:
    # Fields hold only builtin scalars, lists and dicts (`_checker` refuses anything else), so
    # a shallow copy is what msgpack needs: no recursive `asdict` deep copy per message.
    shape = _shape(type(msg))
    body = {name: getattr(msg, name) for name in shape.order}
    for name in shape.omit:
        if body[name] is None:
            del body[name]
    return body


def decode(payload: bytes | bytearray | memoryview, *,
           expect: tuple[type, ...] | type | None = None,
           sender: str | None = None) -> Envelope:
    """Decode and validate one envelope.

    Args:
        payload: the raw bytes.
        expect: the message type(s) allowed on this key; anything else is rejected.
        sender: the id the key says sent it (``robot/<id>/...``); the envelope and the body's
            ``robot`` field must match it.
    """
    raw = bytes(payload)
    env = _MEMO.get(raw) if _MEMO is not None else None
    if env is None:
        env = _unpack(raw)
        if _MEMO is not None:
            if len(_MEMO) >= _MEMO_LIMIT:
                _MEMO.clear()
            _MEMO[raw] = env
    if expect is not None:
        expect_type(env.msg, expect)
    if sender is not None:
        claimed = getattr(env.msg, "robot", env.sender)
        if env.sender != sender or claimed != sender:
            raise ProtocolError("sender", f"{env.sender!r} published under {sender!r}'s key")
    return env


def expect_type(msg: Message, expect: tuple[type, ...] | type) -> Message:
    """`msg`, if it is of a type allowed where it came; else ProtocolError."""
    if not isinstance(msg, expect):
        raise ProtocolError("type", f"{msg.TAG} is not expected here")
    return msg


#: Envelopes decoded before, by their bytes: on when many cores in one process receive the
#: same message (the simulator), off in a process of its own, where each arrives once.
_MEMO: dict[bytes, Envelope] | None = None
_MEMO_LIMIT = 50_000


def remember_decoded(on: bool) -> None:
    """Decode each distinct payload once per process from now on (or no longer). Messages
    are frozen, and no core changes what a message holds."""
    global _MEMO
    _MEMO = {} if on else None


def _unpack(raw: bytes) -> Envelope:
    if len(raw) > MAX_LARGE_PAYLOAD:
        raise ProtocolError("oversized", f"{len(raw)} bytes")
    signature = b""
    try:
        env = msgpack.unpackb(raw, raw=False, strict_map_key=True)
    except msgpack.ExtraData as extra:  # a signature follows the envelope
        env, signature = extra.unpacked, bytes(extra.extra)
    except Exception as exc:  # msgpack raises several unrelated types for garbage
        raise ProtocolError("malformed", f"not msgpack ({type(exc).__name__})") from None
    if not isinstance(env, dict):
        raise ProtocolError("malformed", "envelope is not a map")
    if env.get("v") != VERSION:
        raise ProtocolError("version", f"unknown schema version {env.get('v')!r}")
    cls = _REGISTRY.get(env.get("t")) if isinstance(env.get("t"), str) else None
    if cls is None:
        raise ProtocolError("type", f"unknown message type {env.get('t')!r}")
    if not cls.LARGE and len(raw) > MAX_PAYLOAD:
        raise ProtocolError("oversized", f"{cls.TAG} of {len(raw)} bytes")
    if env.keys() != _FIELDS:
        raise ProtocolError("shape", f"envelope fields {sorted(map(str, env))}")
    who, inc, seq, ts, body = env["from"], env["i"], env["seq"], env["ts"], env["b"]
    if (not isinstance(who, str) or not _is_int(seq) or not _is_int(inc) or not _is_num(ts)
            or not isinstance(body, dict)):
        raise ProtocolError("shape", "envelope field of the wrong type")
    return Envelope(sender=who, seq=int(seq), ts=float(ts), msg=_build(cls, body),
                    incarnation=inc, signed=raw[:len(raw) - len(signature)],
                    signature=signature)


_FIELDS = frozenset({"v", "t", "from", "i", "seq", "ts", "b"})


def _build(cls: type[Message], body: dict[str, Any]) -> Message:
    shape = _shape(cls)
    if not shape.names.issuperset(body):
        extra = set(body) - shape.names
        raise ProtocolError("shape", f"{cls.TAG}: unknown fields {sorted(map(str, extra))}")
    for name in shape.required:
        if name not in body:
            raise ProtocolError("shape", f"{cls.TAG}: missing field {name!r}")
    for name, value in body.items():
        if not shape.checks[name](value):
            raise ProtocolError("shape", f"{cls.TAG}.{name}: wrong type {type(value).__name__}")
    return cls(**body)


@dataclass(frozen=True, slots=True)
class _Shape:
    """What a message body must look like: its field names, the ones without a default, and a
    compiled type check per field (built once per message type, not once per message)."""

    order: tuple[str, ...]  # the fields in declaration order (the encoder's order)
    names: frozenset[str]
    required: tuple[str, ...]
    checks: dict[str, typing.Callable[[Any], bool]]
    omit: tuple[str, ...]  # left out while None (`OMIT_NONE`)


_SHAPES: dict[type, _Shape] = {}


def _shape(cls: type) -> _Shape:
    shape = _SHAPES.get(cls)
    if shape is None:
        hints = typing.get_type_hints(cls)
        fs = fields(cls)  # type: ignore[arg-type]
        shape = _Shape(
            order=tuple(f.name for f in fs),
            names=frozenset(f.name for f in fs),
            required=tuple(f.name for f in fs
                           if f.default is MISSING and f.default_factory is MISSING),
            checks={f.name: _checker(hints[f.name]) for f in fs},
            omit=tuple(f.name for f in fs if f.metadata.get("omit_none")))
        _SHAPES[cls] = shape
    return shape


# The checks see what msgpack decoded: builtin values of exactly these types (never a
# subclass), so an exact type test says it, and costs a third of `isinstance` pairs.
_NUMS = frozenset({int, float})
_STRS = frozenset({str})
_DICTS = frozenset({dict})


def _is_str_num_dict(v: Any) -> bool:
    return type(v) is dict and set(map(type, v)) <= _STRS and set(map(type, v.values())) <= _NUMS


def _is_int(v: Any) -> bool:
    return type(v) is int


def _is_num(v: Any) -> bool:
    return type(v) in _NUMS


def _is_str(v: Any) -> bool:
    return type(v) is str


_SCALARS: dict[Any, typing.Callable[[Any], bool]] = {
    bool: lambda v: isinstance(v, bool),
    int: _is_int,
    float: _is_num,
    str: _is_str,
    bytes: lambda v: isinstance(v, bytes),
    type(None): lambda v: v is None,
}


def _checker(hint: Any) -> typing.Callable[[Any], bool]:
    """A function telling whether a decoded msgpack value matches a type hint (recursively).

    Compiled from the hint once, so that checking a message costs a few calls per field
    instead of a walk through `typing` introspection per value."""
    if hint is Any:
        return lambda v: True
    if hint in _SCALARS:
        return _SCALARS[hint]
    origin = typing.get_origin(hint)
    args = typing.get_args(hint)
    if origin in (Union, types.UnionType):
        if len(args) == 2 and type(None) in args:  # X | None
            one = _checker(next(h for h in args if h is not type(None)))
            return lambda v: v is None or one(v)
        alts = tuple(_checker(h) for h in args)
        return lambda v: any(c(v) for c in alts)
    # Lists and dicts of scalars: the set of their items' exact types, built in C
    # (`set(map(type, v))`), against the types allowed: the same test as one `type(x) is`
    # per item, without a Python-level step per item (a state's Q table is most of a decode).
    if origin is list:
        item = _checker(args[0])
        if item is _is_str:
            return lambda v: type(v) is list and set(map(type, v)) <= _STRS
        if item is _is_num:
            return lambda v: type(v) is list and set(map(type, v)) <= _NUMS
        return lambda v: type(v) is list and all(map(item, v))
    if origin is dict:
        key, item = _checker(args[0]), _checker(args[1])
        if key is _is_str and item is _is_num:
            return _is_str_num_dict
        if key is _is_str and item is _is_str_num_dict:  # a Q table: room -> action -> value
            return lambda v: (type(v) is dict and set(map(type, v)) <= _STRS
                              and set(map(type, v.values())) <= _DICTS
                              and set(map(type, chain.from_iterable(v.values()))) <= _STRS
                              and set(map(type, chain.from_iterable(
                                  map(dict.values, v.values())))) <= _NUMS)
        if key is _is_str:
            return lambda v: (type(v) is dict and set(map(type, v)) <= _STRS
                              and all(map(item, v.values())))
        return lambda v: (type(v) is dict and all(map(key, v))
                          and all(map(item, v.values())))
    raise TypeError(f"no wire check for the type hint {hint!r}")


def finite_or_none(x: Any) -> float | None:
    """A reading as it may go on the wire: a finite float, or None (NaN and inf become None)."""
    try:
        f = float(x)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None
