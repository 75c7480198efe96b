"""An ``.npz`` written while its arrays fill in, block of rows by block of rows.

``numpy.savez`` writes an uncompressed zip (``ZIP_STORED``) of one ``NAME.npy`` per array, in
order, each member with a zip64 local header (numpy forces zip64). With the sizes of every
array known up front, the place of every byte of that file is known before any data exists::

    member n:  local header (30 B + name + 20 B zip64 extra) | npy header | rows 0..l-1 of array n
    then:      central directory | (zip64 end record and locator, past 2 GiB) | end record

so :class:`NpzStream` writes rows ``[a, b)`` of every array to their places as soon as they are
final (``os.pwrite``, no copy of the data), keeps each member's CRC-32 running, and writes the
headers, which hold the CRCs, at :meth:`NpzStream.close`. The result is the file ``numpy.savez``
writes for the same arrays, byte for byte (numpy stamps every member 1980-01-01 00:00:00, the
zip epoch, and so does this); ``numpy.load`` reads it as any ``.npz``.

The arrays must be C-contiguous, of fixed size, and share their leading axis (the frames of a
:class:`formation.record.Record`); rows are written in order. The file is built under
``PATH.tmp`` and renamed to ``PATH`` by :meth:`NpzStream.close`; :meth:`NpzStream.abort`
removes it.
"""
from __future__ import annotations

import io
import os
import struct
import zipfile
import zlib

import numpy as np

_LOCAL = struct.Struct("<4s2B4HL2L2H")                 # zipfile.structFileHeader
_CENTRAL = struct.Struct("<4s4B4HL2L5H2L")             # zipfile.structCentralDir
_END = struct.Struct("<4s4H2LH")                       # zipfile.structEndArchive
_END64 = struct.Struct("<4sQ2H2L4Q")                   # zipfile.structEndArchive64
_END64_LOC = struct.Struct("<4sLQL")                   # zipfile.structEndArchive64Locator
_VERSION = 20                                          # zipfile.DEFAULT_VERSION
_VERSION64 = 45                                        # zipfile.ZIP64_VERSION
_ATTR = 0o600 << 16                                    # ?rw------- as ZipFile.open(name, "w") sets


def npy_header(array: np.ndarray) -> bytes:
    """The ``.npy`` header ``numpy.save`` writes for ``array`` (format 1.0, or 2.0 when too long)."""
    d = np.lib.format.header_data_from_array_1_0(array)
    buf = io.BytesIO()
    try:
        np.lib.format.write_array_header_1_0(buf, d)
    except ValueError:
        buf = io.BytesIO()
        np.lib.format.write_array_header_2_0(buf, d)
    return buf.getvalue()


def _dos(date_time):
    dt = date_time
    return (dt[0] - 1980) << 9 | dt[1] << 5 | dt[2], dt[3] << 11 | dt[4] << 5 | (dt[5] // 2)


class NpzStream:
    """``path`` (``.npz``) of the arrays ``arrays`` (``{name: ndarray}``, written as ``name.npy`` in
    this order), filled by :meth:`write_rows` and finished by :meth:`close`.

    ``date_time``: the members' zip timestamp, ``(Y, M, D, h, m, s)``; numpy.savez's by default.
    """

    def __init__(self, path, arrays: dict, date_time=(1980, 1, 1, 0, 0, 0)):
        self.path = os.fspath(path)
        self.tmp = self.path + ".tmp"
        self.date_time = tuple(date_time)
        if self.date_time[0] < 1980:
            raise ValueError("npz: zip does not support timestamps before 1980")
        self.members = []                    # [name bytes, array, header offset, data offset, npy header, crc]
        rows = None
        offset = 0
        for name, a in arrays.items():
            if not isinstance(a, np.ndarray) or not a.flags.c_contiguous or a.dtype.hasobject or a.ndim == 0:
                raise ValueError(f"npz: {name}: a C-contiguous array of numbers with a leading axis is needed")
            if rows is None:
                rows = a.shape[0]
            elif a.shape[0] != rows:
                raise ValueError(f"npz: {name}: {a.shape[0]} rows, the others have {rows}")
            fname = (name + ".npy").encode("ascii")
            head = npy_header(a)
            data = offset + _LOCAL.size + len(fname) + 20
            self.members.append([fname, a, offset, data, head, zlib.crc32(head)])
            offset = data + len(head) + a.nbytes
        self.rows = rows or 0
        self.start_dir = offset
        self.done = 0                        # rows written so far, of every array
        self.fd = os.open(self.tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
        try:
            for _fname, _a, _h, data, head, _crc in self.members:
                self._pwrite(head, data)
        except BaseException:
            self.abort()
            raise

    @property
    def size(self) -> int:
        """Bytes of the finished file."""
        return self.start_dir + len(self._directory())

    def _pwrite(self, buf, offset):
        view = memoryview(buf).cast("B")
        while view.nbytes:
            n = os.pwrite(self.fd, view, offset)
            view, offset = view[n:], offset + n

    def write_rows(self, stop):
        """Write rows ``[done, stop)`` of every array (they must be final: they are not read again)."""
        stop = min(int(stop), self.rows)
        if self.fd is None:
            raise ValueError("npz: write after close")
        if stop <= self.done:
            return
        a0 = self.done
        for mem in self.members:
            _fname, a, _h, data, head, crc = mem
            row = a.nbytes // self.rows
            block = a[a0:stop].reshape(-1).view(np.uint8)
            mem[5] = zlib.crc32(block, crc)
            self._pwrite(block, data + len(head) + a0 * row)
        self.done = stop

    def _local_header(self, fname, size, crc):
        dosdate, dostime = _dos(self.date_time)
        extra = struct.pack("<HHQQ", 1, 16, size, size)          # forced zip64, as numpy.savez
        return _LOCAL.pack(b"PK\003\004", _VERSION64, 0, 0, zipfile.ZIP_STORED, dostime, dosdate, crc,
                           0xFFFFFFFF, 0xFFFFFFFF, len(fname), len(extra)) + fname + extra

    def _directory(self) -> bytes:
        """Central directory and end records, as ``zipfile.ZipFile._write_end_record`` writes them."""
        limit = zipfile.ZIP64_LIMIT
        dosdate, dostime = _dos(self.date_time)
        out = []
        for fname, a, header_offset, _data, head, crc in self.members:
            size = len(head) + a.nbytes
            extra = []
            if size > limit:
                extra += [size, size]
                file_size = compress_size = 0xFFFFFFFF
            else:
                file_size = compress_size = size
            if header_offset > limit:
                extra.append(header_offset)
                header_offset = 0xFFFFFFFF
            extra_data = struct.pack("<HH" + "Q" * len(extra), 1, 8 * len(extra), *extra) if extra else b""
            # the local header's zip64 extra raised both versions to 4.5 (zipfile keeps the raise)
            out.append(_CENTRAL.pack(b"PK\001\002", _VERSION64, 3, _VERSION64, 0, 0, zipfile.ZIP_STORED,
                                     dostime, dosdate, crc, compress_size, file_size, len(fname),
                                     len(extra_data), 0, 0, 0, _ATTR, header_offset) + fname + extra_data)
        cd = b"".join(out)
        count, cd_size, cd_offset = len(self.members), len(cd), self.start_dir
        tail = b""
        if count > zipfile.ZIP_FILECOUNT_LIMIT or cd_offset > limit or cd_size > limit:
            tail += _END64.pack(b"PK\006\006", 44, 45, 45, 0, 0, count, count, cd_size, cd_offset)
            tail += _END64_LOC.pack(b"PK\006\007", 0, cd_offset + cd_size, 1)
            count, cd_size, cd_offset = min(count, 0xFFFF), min(cd_size, 0xFFFFFFFF), min(cd_offset, 0xFFFFFFFF)
        return cd + tail + _END.pack(b"PK\005\006", 0, 0, count, count, cd_size, cd_offset, 0)

    def close(self):
        """Write what rows remain, the headers and the directory; rename ``PATH.tmp`` to ``PATH``."""
        if self.fd is None:
            raise ValueError("npz: already closed")
        try:
            self.write_rows(self.rows)
            for fname, a, header_offset, _data, head, crc in self.members:
                self._pwrite(self._local_header(fname, len(head) + a.nbytes, crc), header_offset)
            self._pwrite(self._directory(), self.start_dir)
            os.close(self.fd)
            self.fd = None
            os.replace(self.tmp, self.path)
        except BaseException:
            self.abort()
            raise

    def abort(self):
        """Stop and remove the unfinished file."""
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None
        try:
            os.remove(self.tmp)
        except FileNotFoundError:
            pass
