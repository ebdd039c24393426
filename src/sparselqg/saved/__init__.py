"""Designs and strategies saved to files a robot can load: ``.npz`` with a JSON
header, no pickle.

A file holds one :class:`~sparselqg.design.EstimatorDesign`, one
:class:`~sparselqg.nash.NashStrategy`, or both. Its header (a JSON document
stored as bytes in the archive) gives the format and its version, the sparselqg
version, what the file holds and every field's kind, the fingerprints of the
game and the observations when they were given, and a SHA-256 checksum over the
header and every array (name, dtype, shape, bytes): docs/file_format.md specifies
every key, the header's JSON schema and the checksum in terms any language can
follow (:func:`~sparselqg.saved.schema.checksum`). Arrays are stored as numpy
writes them, so a round trip is exact, bit for bit. Only numpy is needed to
read them. Files are written atomically (a reader sees the old file or the new
one).

The checksum is not a signature (anyone can recompute it), so a file is
trusted no further than it is checked. Reading
(:func:`~sparselqg.saved.checks.read_checked`) goes in this
order, and nothing is allocated beyond what the checked header declares:

1. the path must be a regular file (a named pipe would block, :mod:`._files`);
2. the archive's directory: every member an ``.npy`` of a name the header will
   declare, its stored size no more than deflate can expand (1032:1), the sizes
   together no more than the file's;
3. the header (at most :data:`MAX_HEADER_BYTES`), parsed as JSON and checked
   against the schema (:data:`FIELDS`): every key, its type and its value;
4. every array's ``.npy`` header: dtype (real float64, or bool where declared)
   and shape, consistent with each other and with the sizes the header records
   (agents N, horizon T, states n, controls m, each agent's rows p_i and sensors
   P_i), and its size in the archive what that shape takes;
5. the arrays, then the checksum, then their values (gains, Γ, α, A, B and C
   finite; λ not negative; r_th in (0, 1]).

Each refusal names the file and the field. Loading with the game or the
observations also refuses a file saved for others (sizes, then fingerprints).

The modules, by job: :mod:`~sparselqg.saved.schema` (the layout: every field a
file may hold, and the checksum), :mod:`~sparselqg.saved.checks` (reading an
untrusted file, every check above) and :mod:`~sparselqg.saved.files` (save and
load).
"""

from __future__ import annotations

from .files import inspect, load, load_design, load_robot, load_strategy, save
from .schema import FIELDS, FORMAT, FORMAT_VERSION, MAX_HEADER_BYTES

__all__ = ["FORMAT", "FORMAT_VERSION", "FIELDS", "MAX_HEADER_BYTES", "save", "load",
           "load_design", "load_strategy", "load_robot", "inspect"]
