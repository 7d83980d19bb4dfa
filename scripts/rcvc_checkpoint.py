"""Read and write rcvc checkpoints (``.rcvc``).

The format is specified in ``docs/checkpoint_format.md``; this module follows
it byte for byte (the C++ reader ``rcvc_depth::core::Checkpoint`` is written
from the same text).  Layout, all integers little-endian::

    magic "RCVCCKPT" | uint32 version (1) | uint32 card_len | card (UTF-8)
    uint32 count
    count x { uint32 name_len | name | uint8 dtype | uint8 ndim
              | ndim x int64 dims | uint64 nbytes | data }
    uint32 CRC-32 (zlib) of every byte before it | "RCVCEND!"

dtype codes: 0 = float32, 1 = float16, 2 = int64.

Only numpy is needed; no pickling is involved.

    >>> write_checkpoint("model.rcvc", {"format": "rcvc-checkpoint"},
    ...                  OrderedDict(w=np.zeros((2, 3), np.float32)))
    >>> card, tensors = read_checkpoint("model.rcvc")
"""

import math
import os
import struct
import zlib
from collections import OrderedDict

import numpy as np

__all__ = ["MAGIC", "END_MAGIC", "VERSION", "DTYPES", "write_checkpoint",
           "read_checkpoint"]

MAGIC = b"RCVCCKPT"
END_MAGIC = b"RCVCEND!"
VERSION = 1

# code -> little-endian numpy dtype
DTYPES = {0: np.dtype("<f4"), 1: np.dtype("<f2"), 2: np.dtype("<i8")}
_CODE_OF_KIND = {np.dtype(np.float32): 0, np.dtype(np.float16): 1,
                 np.dtype(np.int64): 2}
_DTYPE_NAMES = {0: "float32", 1: "float16", 2: "int64"}


class _Crc32:
    """Incremental CRC-32 (zlib's polynomial, as the C++ reader computes it)."""

    def __init__(self):
        self.value = 0

    def update(self, data):
        self.value = zlib.crc32(data, self.value)

    def digest(self):
        return self.value & 0xFFFFFFFF


# --------------------------------------------------------------------------
# Card


def _card_value(v):
    if isinstance(v, (bool, np.bool_)):
        return "true" if v else "false"
    return str(v)


def _encode_card(path, card):
    lines = []
    for k, v in card.items():
        k = str(k)
        v = _card_value(v)
        if not k or ":" in k or k != k.strip() or any(c in k for c in "\r\n"):
            raise ValueError("%s: bad card key %r (must be non-empty, without "
                             "':', newlines or surrounding spaces)" % (path, k))
        if any(c in v for c in "\r\n"):
            raise ValueError("%s: card value of %r contains a newline" % (path, k))
        if v != v.strip():
            raise ValueError("%s: card value of %r has leading/trailing "
                             "whitespace" % (path, k))
        lines.append("%s: %s\n" % (k, v))
    return "".join(lines).encode("utf-8")


def _decode_card(path, raw):
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ValueError("%s: model card is not valid UTF-8 (%s)" % (path, e))
    card = OrderedDict()
    for n, line in enumerate(text.splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        key, sep, value = line.partition(":")
        if not sep or not key.strip():
            raise ValueError("%s: model card line %d is not 'key: value': %r"
                             % (path, n, line))
        card[key.strip()] = value.strip()
    return card


# --------------------------------------------------------------------------
# Writing


def write_checkpoint(path, card, tensors):
    """Write ``card`` (dict) and ``tensors`` (ordered name -> array) to ``path``.

    Arrays must be float32, float16 or int64 (numpy arrays, or anything
    ``np.asarray`` accepts, e.g. CPU torch tensors).  Card values are written
    as ``str(v)``, booleans as ``true``/``false``.  The file is written to
    ``path + '.tmp.<pid>'``, fsynced and renamed over ``path``.
    """
    path = os.fspath(path)
    card_bytes = _encode_card(path, card)
    prepared = []
    for name, arr in tensors.items():
        if not isinstance(name, str) or not name:
            raise ValueError("%s: tensor name %r must be a non-empty string"
                             % (path, name))
        a = np.asarray(arr)
        code = _CODE_OF_KIND.get(a.dtype.newbyteorder("="))
        if code is None:
            raise ValueError("%s: tensor '%s' has dtype %s; only float32, "
                             "float16 and int64 are allowed" % (path, name, a.dtype))
        a = np.asarray(a, dtype=DTYPES[code], order="C")  # keeps 0-d arrays
        prepared.append((name.encode("utf-8"), code, a))

    tmp = "%s.tmp.%d" % (path, os.getpid())
    h = _Crc32()
    try:
        with open(tmp, "wb") as f:
            def put(b):
                h.update(b)
                f.write(b)

            put(MAGIC + struct.pack("<II", VERSION, len(card_bytes)) + card_bytes)
            put(struct.pack("<I", len(prepared)))
            for bname, code, a in prepared:
                hdr = struct.pack("<I", len(bname)) + bname
                hdr += struct.pack("<BB", code, a.ndim)
                hdr += struct.pack("<%dq" % a.ndim, *a.shape)
                hdr += struct.pack("<Q", a.nbytes)
                put(hdr)
                put(memoryview(a.reshape(-1)).cast("B"))
            f.write(struct.pack("<I", h.digest()) + END_MAGIC)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    try:  # make the rename durable too
        dfd = os.open(os.path.dirname(os.path.abspath(path)), os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)
    except OSError:
        pass


# --------------------------------------------------------------------------
# Reading


def read_checkpoint(path):
    """Read ``path``; return ``(card, tensors)``.

    ``card`` is an OrderedDict str -> str, ``tensors`` an OrderedDict
    name -> numpy array (native byte order, writable copies).  Raises
    ``ValueError`` naming the file and the problem for anything malformed:
    bad magic, unsupported version, truncation, bad dtype or nbytes, hash
    mismatch, bad end magic or trailing bytes.
    """
    path = os.fspath(path)
    with open(path, "rb") as f:
        data = f.read()
    size = len(data)
    pos = 0

    def need(n, what):
        if pos + n > size:
            raise ValueError("%s: truncated: %s needs %d bytes at offset %d, "
                             "file has %d" % (path, what, n, pos, size))

    need(8, "magic")
    if data[:8] != MAGIC:
        raise ValueError("%s: bad magic %r (expected %r): not an rcvc checkpoint"
                         % (path, data[:8], MAGIC))
    pos = 8
    need(8, "header")
    version, card_len = struct.unpack_from("<II", data, pos)
    if version != VERSION:
        raise ValueError("%s: unsupported version %d (this reader knows %d)"
                         % (path, version, VERSION))
    pos += 8
    need(card_len, "model card")
    card = _decode_card(path, data[pos:pos + card_len])
    pos += card_len
    need(4, "tensor count")
    (count,) = struct.unpack_from("<I", data, pos)
    pos += 4

    tensors = OrderedDict()
    for idx in range(count):
        what = "tensor #%d header" % idx
        need(4, what)
        (name_len,) = struct.unpack_from("<I", data, pos)
        pos += 4
        need(name_len, "tensor #%d name" % idx)
        try:
            name = data[pos:pos + name_len].decode("utf-8")
        except UnicodeDecodeError:
            raise ValueError("%s: tensor #%d name is not valid UTF-8 (offset %d)"
                             % (path, idx, pos))
        pos += name_len
        need(2, "tensor '%s' dtype/ndim" % name)
        code, ndim = struct.unpack_from("<BB", data, pos)
        pos += 2
        if code not in DTYPES:
            raise ValueError("%s: tensor '%s' has unknown dtype code %d"
                             % (path, name, code))
        need(8 * ndim, "tensor '%s' dims" % name)
        dims = struct.unpack_from("<%dq" % ndim, data, pos)
        pos += 8 * ndim
        if any(d < 0 for d in dims):
            raise ValueError("%s: tensor '%s' has negative dims %s"
                             % (path, name, list(dims)))
        need(8, "tensor '%s' nbytes" % name)
        (nbytes,) = struct.unpack_from("<Q", data, pos)
        pos += 8
        dt = DTYPES[code]
        expected = math.prod(dims) * dt.itemsize
        if nbytes != expected:
            raise ValueError("%s: tensor '%s': nbytes %d does not match shape %s "
                             "of %s (%d bytes)" % (path, name, nbytes, list(dims),
                                                   _DTYPE_NAMES[code], expected))
        need(nbytes, "tensor '%s'" % name)
        if name in tensors:
            raise ValueError("%s: duplicate tensor name '%s'" % (path, name))
        arr = np.frombuffer(data, dtype=dt, count=nbytes // dt.itemsize,
                            offset=pos).reshape(dims)
        tensors[name] = arr.astype(dt.newbyteorder("="), copy=True)
        pos += nbytes

    hashed_end = pos
    need(4, "crc32")
    (stored,) = struct.unpack_from("<I", data, pos)
    pos += 4
    need(8, "end magic")
    if data[pos:pos + 8] != END_MAGIC:
        raise ValueError("%s: bad end magic %r at offset %d (expected %r)"
                         % (path, data[pos:pos + 8], pos, END_MAGIC))
    pos += 8
    if pos != size:
        raise ValueError("%s: %d trailing bytes after end magic (offset %d)"
                         % (path, size - pos, pos))
    computed = zlib.crc32(memoryview(data)[:hashed_end]) & 0xFFFFFFFF
    if computed != stored:
        raise ValueError("%s: hash mismatch: stored %08x, computed %08x "
                         "(file is corrupt)" % (path, stored, computed))
    return card, tensors
