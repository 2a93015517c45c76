"""The .animz container: a file header, then self-checking records, then an index and a trailer.

Byte layout (all integers little-endian; see schemas/FORMAT.md):

    file header  magic(8) major(u16) minor(u16) json_len(u32) json crc32(u32 over all before)
    record       b"AZRC" kind(u8) pad(3) meta_len(u32) body_len(u64) head_crc(u32)
                 meta json, body, crc32(meta+body)(u32)
    trailer      index_offset(u64) crc32(u32 of offset) b"AZEND\\0\\0\\1"

The head crc guards the lengths, so a lying length is caught before anything is allocated;
records can be found again by scanning, so a truncated or still-growing file stays readable.
"""
from __future__ import annotations

import functools
import json
import os
import struct
import zlib
from dataclasses import dataclass
from typing import BinaryIO, Iterator

from pipeline.atomic import read_error
from pipeline.chunkmeta import expand as expand_chunk_meta
from stages.errors import CorruptChunkError, FormatError, TruncatedError

MAGIC = b"\x89ANIMZ\r\n"
FORMAT_MAJOR, FORMAT_MINOR = 1, 6  # 1.6: faces as corner copies; 1.5: chunks coded against earlier frames; 1.4: welded vertices; 1.3: bit-plane residual streams; 1.2: tree layers, stored forests, normals with
# lengths (1.1: stream descriptors)
FORMAT_VERSION = (FORMAT_MAJOR, FORMAT_MINOR)
RECORD_MAGIC = b"AZRC"
TRAILER_MAGIC = b"AZEND\x00\x00\x01"

KIND_LAYER, KIND_TOPOLOGY, KIND_CHUNK, KIND_INDEX, KIND_ASSET, KIND_ATTRIBUTE = 1, 2, 3, 4, 5, 6
KIND_TREE_LAYER = 7  # format 1.2: one layer of a --keep-layers file (a 1.1 reader skips it as damage)
KIND_NAMES = {KIND_LAYER: "layer", KIND_TOPOLOGY: "topology", KIND_CHUNK: "chunk", KIND_INDEX: "index",
              KIND_ASSET: "asset", KIND_ATTRIBUTE: "attribute", KIND_TREE_LAYER: "tree_layer"}

_FILE_HEAD = struct.Struct("<8sHHI")
_RECORD_HEAD = struct.Struct("<4sB3xIQ")
_CRC = struct.Struct("<I")
_TRAILER = struct.Struct("<QI8s")
MAX_META = 64 << 20


def _json_bytes(obj) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


def _parse_json(data: bytes, what: str):
    try:
        return json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError) as exc:
        raise FormatError(f"{what}: metadata is not valid JSON ({exc})") from None


@dataclass(frozen=True)
class RecordRef:
    kind: int
    offset: int      # of the record's first byte
    stored_meta: dict  # as written (a chunk's may be compact: chunkmeta.py)
    body_offset: int
    body_length: int
    end: int         # offset just past the record

    @functools.cached_property
    def meta(self) -> dict:
        """The metadata, a chunk's expanded to full codec configs at first use (a cold open
        of one frame expands one chunk's, not every chunk's)."""
        return expand_chunk_meta(self.stored_meta) if self.kind in (KIND_CHUNK, KIND_ATTRIBUTE) else self.stored_meta


def encode_record(kind: int, meta: dict, body: bytes) -> bytes:
    meta_bytes = _json_bytes(meta)
    head = _RECORD_HEAD.pack(RECORD_MAGIC, kind, len(meta_bytes), len(body))
    head += _CRC.pack(zlib.crc32(head))
    tail = _CRC.pack(zlib.crc32(body, zlib.crc32(meta_bytes)))
    return head + meta_bytes + body + tail


def encode_file_header(header: dict) -> bytes:
    meta = _json_bytes(header)
    head = _FILE_HEAD.pack(MAGIC, FORMAT_MAJOR, FORMAT_MINOR, len(meta)) + meta
    return head + _CRC.pack(zlib.crc32(head))


class ContainerWriter:
    """Appends records to an open binary file; each record is flushed when written."""

    def __init__(self, fh: BinaryIO, header: dict):
        self._fh = fh
        self._index = []
        self._write(encode_file_header(header))

    @property
    def offset(self) -> int:
        return self._fh.tell()

    def _write(self, data: bytes):
        self._fh.write(data)

    def append(self, kind: int, meta: dict, body: bytes, index_entry: dict | None = None) -> int:
        offset = self.offset
        data = encode_record(kind, meta, body)
        self._write(data)
        self._fh.flush()
        entry = {"kind": KIND_NAMES[kind], "offset": offset, "length": len(data)}
        entry.update(index_entry or {})
        self._index.append(entry)
        return offset

    def finish(self, extra: dict | None = None):
        offset = self.offset
        meta = {"records": self._index, **(extra or {})}
        self._write(encode_record(KIND_INDEX, meta, b""))
        packed = struct.pack("<Q", offset)
        self._write(_TRAILER.pack(offset, zlib.crc32(packed), TRAILER_MAGIC))
        self._fh.flush()


class ContainerFile:
    """Random-access view of a container: header, record list (from the index or by scanning)."""

    def __init__(self, path: str):
        self.path = path
        try:
            self._fh = open(path, "rb")
        except OSError as exc:
            raise FormatError(f"{path}: cannot open ({exc.strerror})") from None
        self.size = os.fstat(self._fh.fileno()).st_size
        self.header, self._data_start = self._read_header()
        self.complete = False
        self.damage: list[str] = []
        self.records = self._records_from_index()
        if self.records is None:
            self.records = list(self._scan())

    def close(self):
        self._fh.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _read_at(self, offset: int, length: int) -> bytes:
        if offset < 0 or length < 0 or offset > self.size:
            raise TruncatedError(f"{self.path}: offset {offset} lies outside the file ({self.size} bytes)")
        data = self._read_raw(offset, length)
        if len(data) != length:
            raise TruncatedError(f"{self.path}: file ends at byte {offset + len(data)}, "
                                 f"a structure needs bytes up to {offset + length}")
        return data

    def _read_raw(self, offset: int, length: int) -> bytes:
        """Up to ``length`` bytes at ``offset``; an OS error names this file (a read error must
        not pass for one of the output being written)."""
        try:
            self._fh.seek(offset)
            return self._fh.read(length)
        except OSError as exc:
            raise read_error(exc, self.path) from exc

    def _read_header(self):
        if self.size < _FILE_HEAD.size + _CRC.size:
            raise TruncatedError(f"{self.path}: too short to be an .animz file ({self.size} bytes)")
        magic, major, minor, meta_len = _FILE_HEAD.unpack(self._read_at(0, _FILE_HEAD.size))
        if magic != MAGIC:
            raise FormatError(f"{self.path}: not an .animz file (bad magic number)")
        if major != FORMAT_MAJOR:
            raise FormatError(f"{self.path}: format version {major}.{minor} is not supported "
                              f"(this animz reads {FORMAT_MAJOR}.x)")
        if meta_len > min(MAX_META, self.size):
            raise FormatError(f"{self.path}: header declares {meta_len} bytes, more than the file")
        end = _FILE_HEAD.size + meta_len
        raw = self._read_at(0, end + _CRC.size)
        if zlib.crc32(raw[:end]) != _CRC.unpack(raw[end:])[0]:
            raise FormatError(f"{self.path}: file header fails its checksum")
        header = _parse_json(raw[_FILE_HEAD.size:end], f"{self.path}: header")
        if not isinstance(header, dict):
            raise FormatError(f"{self.path}: header is not a JSON object")
        return header, end + _CRC.size

    def _record_at(self, offset: int) -> RecordRef:
        """Parse the record at ``offset``; verifies the head crc, not the body."""
        hs = _RECORD_HEAD.size + _CRC.size
        head = self._read_at(offset, hs)
        magic, kind, meta_len, body_len = _RECORD_HEAD.unpack(head[:_RECORD_HEAD.size])
        if magic != RECORD_MAGIC:
            raise FormatError(f"{self.path}: no record at byte {offset}")
        if zlib.crc32(head[:_RECORD_HEAD.size]) != _CRC.unpack(head[_RECORD_HEAD.size:])[0]:
            raise FormatError(f"{self.path}: record head at byte {offset} fails its checksum")
        if kind not in KIND_NAMES:
            raise FormatError(f"{self.path}: record at byte {offset} has unknown kind {kind}")
        end = offset + hs + meta_len + body_len + _CRC.size
        if meta_len > MAX_META or end > self.size:
            raise TruncatedError(f"{self.path}: record at byte {offset} runs past the end of the file")
        meta_raw = self._read_at(offset + hs, meta_len)
        meta = _parse_json(meta_raw, f"{self.path}: record at byte {offset}")
        if not isinstance(meta, dict):
            raise FormatError(f"{self.path}: record at byte {offset}: metadata is not an object")
        return RecordRef(kind=kind, offset=offset, stored_meta=meta, body_offset=offset + hs + meta_len,
                         body_length=body_len, end=end)

    def verify(self, ref: RecordRef) -> None:
        """Check the record's meta+body crc; raises CorruptChunkError naming the chunk."""
        hs = _RECORD_HEAD.size + _CRC.size
        raw = self._read_at(ref.offset + hs, ref.end - ref.offset - hs)
        if zlib.crc32(raw[:-4]) != _CRC.unpack(raw[-4:])[0]:
            meta = ref.meta
            where = ""
            if ref.kind in (KIND_CHUNK, KIND_ATTRIBUTE):
                first = meta.get("first")
                count = meta.get("count")
                where = f" (track {meta.get('track')}, frames {first}..{first + count - 1})" \
                    if isinstance(first, int) and isinstance(count, int) else ""
            raise CorruptChunkError(
                f"{self.path}: {KIND_NAMES[ref.kind]} record at byte {ref.offset}{where} "
                f"fails its checksum", track=meta.get("track"),
                frames=(meta.get("first"), meta.get("count")))

    def body(self, ref: RecordRef) -> bytes:
        """The record's body, after checking its checksum."""
        self.verify(ref)
        return self._read_at(ref.body_offset, ref.body_length)

    def _records_from_index(self):
        if self.size < self._data_start + _TRAILER.size:
            return None
        offset, crc, magic = _TRAILER.unpack(self._read_at(self.size - _TRAILER.size, _TRAILER.size))
        if magic != TRAILER_MAGIC or crc != zlib.crc32(struct.pack("<Q", offset)):
            return None
        try:
            index = self._record_at(offset)
            if index.kind != KIND_INDEX or index.end != self.size - _TRAILER.size:
                return None
            self.verify(index)
            from pipeline.schema import check
            check(index.meta, "index", f"{self.path}: index")
            refs = []
            for entry in index.meta.get("records", []):
                ref = self._record_at(int(entry["offset"]))
                if KIND_NAMES[ref.kind] != entry.get("kind"):
                    return None
                refs.append(ref)
        except (FormatError, KeyError, TypeError, ValueError):
            self.damage.append("index unusable; records found by scanning")
            return None
        self.complete = True
        self.index_meta = index.meta
        return refs

    def _scan(self) -> Iterator[RecordRef]:
        """Walk the records from the start; resynchronise on the record magic after damage."""
        offset = self._data_start
        while offset < self.size:
            try:
                ref = self._record_at(offset)
            except TruncatedError as exc:
                self.damage.append(f"truncated at byte {offset} ({exc})")
                return
            except FormatError as exc:
                self.damage.append(str(exc))
                offset = self._find_magic(offset + 1)
                if offset < 0:
                    return
                continue
            if ref.kind == KIND_INDEX:
                return
            yield ref
            offset = ref.end

    def _find_magic(self, start: int) -> int:
        step = 1 << 20
        pos = start
        while pos < self.size:
            block = self._read_raw(pos, step + len(RECORD_MAGIC) - 1)
            hit = block.find(RECORD_MAGIC)
            if hit >= 0:
                return pos + hit
            pos += step
        return -1
