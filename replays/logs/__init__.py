"""Defensive streaming reader for teapluck MCAP logs.

Why not ``mcap.stream_reader.StreamReader``: it raises on the first bad chunk
CRC and stops, so one flipped byte would hide the rest of a field run. This
reader walks the MCAP records itself (opcode, u64 length, body), in file
order -- which is the core's dispatch order for inputs and outputs -- one
record at a time, so a log of any length is read in bounded memory, and:

* a **truncated** file yields everything before the cut, including the intact
  prefix of the chunk that was being written (zstd streams decompress
  incrementally);
* a **corrupted chunk** (bad CRC, undecompressable, malformed records) is
  skipped and reported with how many messages it held (from the message
  index records that follow it); reading continues with the next record, and
  a damaged record *length* is recovered from by scanning for the next
  plausible chunk header;
* a log of a **newer log-format version** is read anyway, with a problem
  saying so: whatever this version understands is returned.

Everything that could not be read is described in :attr:`LogReader.problems`
(never silently dropped); a non-empty list means "something was lost or
skipped", and the CLIs exit non-zero on it.

The package's modules, one thing each: :mod:`.reader` (the walk),
:mod:`.records` (the MCAP wire format), :mod:`.recovery` (reading on past
damage), :mod:`.payloads` (message bodies and metadata as values),
:mod:`.protobuf` (camera frames without the protobuf library),
:mod:`.prefetch` (the walk on a thread of its own) and :mod:`.pagecache`.
"""
from teapluck.replays.logs.payloads import check_fields, loads, refuse_json_constant
from teapluck.replays.logs.protobuf import decode_image
from teapluck.replays.logs.reader import LogError, LogReader, Progress, open_log
from teapluck.replays.logs.records import Batch, LogMessage

__all__ = ["Batch", "LogError", "LogMessage", "LogReader", "Progress", "check_fields", "decode_image", "loads",
           "open_log", "refuse_json_constant"]
