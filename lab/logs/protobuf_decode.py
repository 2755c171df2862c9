"""Protobuf messages of an MCAP file back to dicts, from the schema the file carries.

An MCAP ``protobuf`` schema is a serialised ``FileDescriptorSet`` (the foxglove-sdk writes its
own); the wire format is small (varints, fixed 32/64-bit, length-delimited), so reading our
Foxglove topics back needs no protobuf runtime: :class:`Decoder` parses the descriptors with
the same wire reader and then decodes messages by field number.  Missing fields read as absent
(proto3 defaults are not filled in); repeated fields are lists.
"""
from __future__ import annotations

import struct
from typing import Any, Iterator

_SCALAR = {1: "d", 2: "f", 6: "Q", 7: "I", 15: "i", 16: "q"}     # fixed-width types
_VARINT_SIGNED = {3, 5, 18, 17}       # int64, int32, sint64, sint32 (zigzag for 17/18)


def _varint(buf: bytes, i: int) -> tuple[int, int]:
    shift = value = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, i
        shift += 7


def fields(buf: bytes) -> Iterator[tuple[int, int, Any]]:
    """(field number, wire type, raw value) of one message's fields, in order."""
    i, n = 0, len(buf)
    while i < n:
        key, i = _varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(buf, i)
        elif wire == 1:
            value, i = buf[i:i + 8], i + 8
        elif wire == 2:
            size, i = _varint(buf, i)
            value, i = buf[i:i + size], i + size
        elif wire == 5:
            value, i = buf[i:i + 4], i + 4
        else:
            raise ValueError(f"protobuf wire type {wire} not supported")
        yield number, wire, value


def _scalar(ftype: int, wire: int, raw):
    if ftype in _SCALAR:
        return struct.unpack("<" + _SCALAR[ftype], raw)[0]
    if ftype in (17, 18):
        return (raw >> 1) ^ -(raw & 1)
    if ftype in _VARINT_SIGNED and raw >= 1 << 63:
        return raw - (1 << 64)
    if ftype == 8:
        return bool(raw)
    if ftype == 9:
        return bytes(raw).decode()
    return bytes(raw) if ftype == 12 else raw


class Decoder:
    """Messages of one ``FileDescriptorSet``: ``decode(type_name, data) -> dict``."""

    def __init__(self, descriptor_set: bytes):
        self.types: dict[str, dict[int, tuple[str, int, bool, str]]] = {}
        for number, _, file in fields(descriptor_set):
            if number != 1:
                continue
            package = next((bytes(v).decode() for k, _, v in fields(file) if k == 2), "")
            for k, _, msg in fields(file):
                if k == 4:
                    self._message(package, msg)

    def _message(self, scope: str, msg: bytes) -> None:
        name = next(bytes(v).decode() for k, _, v in fields(msg) if k == 1)
        full = f"{scope}.{name}" if scope else name
        table = self.types[full] = {}
        for k, _, v in fields(msg):
            if k == 2:
                f = {fk: fv for fk, _, fv in fields(v)}
                table[f[3]] = (bytes(f[1]).decode(), f.get(5, 0), f.get(4) == 3,
                               bytes(f.get(6, b"")).decode().lstrip("."))
            elif k == 3:
                self._message(full, v)

    def decode(self, type_name: str, data: bytes) -> dict[str, Any]:
        out: dict[str, Any] = {}
        table = self.types[type_name]
        for number, wire, raw in fields(data):
            spec = table.get(number)
            if spec is None:
                continue
            name, ftype, repeated, sub = spec
            if ftype == 11:
                values = [self.decode(sub, raw)]
            elif wire == 2 and ftype not in (9, 12):          # packed repeated scalars
                values = self._packed(ftype, raw)
            else:
                values = [_scalar(ftype, wire, raw)]
            if repeated:
                out.setdefault(name, []).extend(values)
            else:
                out[name] = values[-1]
        return out

    @staticmethod
    def _packed(ftype: int, raw: bytes) -> list:
        if ftype in _SCALAR:
            fmt = _SCALAR[ftype]
            return list(struct.unpack(f"<{len(raw) // struct.calcsize(fmt)}{fmt}", raw))
        out, i = [], 0
        while i < len(raw):
            v, i = _varint(raw, i)
            out.append(_scalar(ftype, 0, v))
        return out
