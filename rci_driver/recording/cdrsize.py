"""The exact CDR length of an rclpy message, to trim what `serialize_message` returns; and where
each field's data sits in those bytes (for writers that fill a serialized message in place).

rmw_fastrtps's rmw_serialize (Jazzy) reports its *estimated* size as the buffer length, so a
JointState comes back up to 8 bytes longer than its CDR, with undefined bytes at the end. DDS
sends the exact length, and strict readers (rosbags) refuse the longer form; so the recorder
computes the real length from the message (XCDR1: each primitive aligned to its size from the
end of the 4-byte encapsulation header) and cuts there.
"""

from __future__ import annotations

from functools import cache

from rosidl_parser import definition as d

_SIZES = {"boolean": 1, "octet": 1, "char": 1, "uint8": 1, "int8": 1, "int16": 2, "uint16": 2,
          "wchar": 2, "int32": 4, "uint32": 4, "float": 4, "int64": 8, "uint64": 8,
          "double": 8, "long double": 16}


def _align(pos: int, n: int) -> int:
    return (pos + n - 1) & -n if n > 1 else pos


def _string_size(pos: int, value: str) -> int:
    return _align(pos, 4) + 4 + len(value.encode()) + 1


def _element(t):
    """A function (pos, value) -> pos after one value of type t."""
    if isinstance(t, d.BasicType):
        size = _SIZES[t.typename]
        return lambda pos, _v: _align(pos, size) + size
    if isinstance(t, d.AbstractWString):
        raise TypeError("wstring: its CDR form depends on the rmw")
    if isinstance(t, d.AbstractString):
        return _string_size
    if isinstance(t, d.NamespacedType):
        return lambda pos, v: _walk(type(v))(pos, v)
    raise TypeError(f"no CDR size rule for {t!r}")


def _field(t):
    if isinstance(t, (d.Array, d.AbstractSequence)):
        inner = t.value_type
        counted = isinstance(t, d.AbstractSequence)
        if isinstance(inner, d.BasicType):
            size = _SIZES[inner.typename]

            def basic(pos, v):
                if counted:
                    pos = _align(pos, 4) + 4
                n = len(v)
                return _align(pos, size) + n * size if n else pos
            return basic
        elem = _element(inner)

        def each(pos, v):
            if counted:
                pos = _align(pos, 4) + 4
            for x in v:
                pos = elem(pos, x)
            return pos
        return each
    return _element(t)


@cache
def _walk(cls):
    fields = [(name.lstrip("_"), _field(t)) for name, t in
              zip((s for s in cls.__slots__ if s != "_check_fields"), cls.SLOT_TYPES,
                  strict=True)]
    if not fields:  # an empty structure is serialized as one uint8
        return lambda pos, _v: pos + 1

    def walk(pos, msg):
        for name, f in fields:
            pos = f(pos, getattr(msg, name))
        return pos
    return walk


def cdr_size(msg) -> int:
    """Bytes of `msg` in CDR, the 4-byte encapsulation header included."""
    return 4 + _walk(type(msg))(0, msg)


def serialize(msg) -> bytes:
    """rclpy's serialize_message, cut to the message's real CDR length."""
    from rclpy.serialization import serialize_message

    data = serialize_message(msg)
    try:
        n = cdr_size(msg)
    except TypeError:  # a wstring somewhere: keep rmw's length
        return data
    return data if len(data) <= n else data[:n]


def data_offsets(msg) -> dict[str, int]:
    """{dotted field name: byte offset of its data in serialize(msg)} (the 4-byte encapsulation
    header included): a basic field's value, an array's or a sequence's first element (after
    its count), a string's count; nested messages give their fields as "header.stamp.sec", and
    "" is the end (the message's length). Valid for messages with the same sequence lengths and
    strings as `msg`."""
    out: dict[str, int] = {}
    out[""] = 4 + _offsets(msg, "", 0, out)
    return out


def _offsets(msg, prefix: str, pos: int, out: dict[str, int]) -> int:
    cls = type(msg)
    names = [s.lstrip("_") for s in cls.__slots__ if s != "_check_fields"]
    for field, t in zip(names, cls.SLOT_TYPES, strict=True):
        name, v = prefix + field, getattr(msg, field)
        if isinstance(t, (d.Array, d.AbstractSequence)) and isinstance(t.value_type, d.BasicType):
            size = _SIZES[t.value_type.typename]
            if isinstance(t, d.AbstractSequence):
                pos = _align(pos, 4) + 4
            pos = _align(pos, size) if len(v) else pos
            out[name] = 4 + pos
            pos += len(v) * size
        elif isinstance(t, d.NamespacedType):
            pos = _offsets(v, name + ".", pos, out)
        elif isinstance(t, d.BasicType):
            size = _SIZES[t.typename]
            pos = _align(pos, size)
            out[name] = 4 + pos
            pos += size
        else:  # strings, sequences of strings or of messages: where they start
            out[name] = 4 + _align(pos, 4)
            pos = _field(t)(pos, v)
    return pos
