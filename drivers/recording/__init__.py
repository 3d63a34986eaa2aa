"""Recordings: a rosbag2 directory in MCAP storage that ROS 2, Foxglove and we all read.

A recording is a device on disk: this package writes it (capture) and reads it
(``replay://``, ``tunnelbot replay``, ``tunnelbot reconstruct``). docs/recording.md
describes the format: the layout ``ros2 bag record -s mcap`` makes (``REC/metadata.yaml``
and ``REC/REC.mcap``, or ``REC_0.mcap``, ``REC_1.mcap``... when split), the topics and
their standard ROS 2 (Jazzy) message types, and why a crash or a flipped bit costs only
what it touches.

Invariants the modules keep, and why:

- one chunk per frame, flushed before ``write_frame`` returns, ``/kinect/frame_info`` last:
  a SIGKILL loses only the frame in flight, and a frame without its commit mark is never
  returned;
- every chunk has a CRC and every file a summary CRC: a damaged chunk is found, named with
  the frames it held, and skipped; nothing else is lost and nothing damaged is returned;
- an unclosed or damaged file is repaired in place (no copy: a full disk is one reason it
  is needed), cutting only the torn tail, and the repair is recorded in ``recovery.json``;
- metadata.yaml is written last and checked against the files it lists; the files, not
  it, are the authority.

Modules: :mod:`.topics` (topics, message builders), :mod:`.writer` (and :mod:`.filewriter`,
one file being written), :mod:`.reader`, :mod:`.chunks` (one MCAP file chunk by chunk,
checked), :mod:`.recovery` (and :mod:`.scan`, the walk of a file with no summary),
:mod:`.metadata` (metadata.yaml).
"""

from .chunks import FileSummary
from .metadata import is_recording
from .reader import Damage, OdometryTrack, RecordingReader
from .recovery import Recovery, recover
from .topics import FORMAT_VERSION, MIB, TOPICS, RecordingError, RecordingFullError
from .writer import RecordingWriter, WriterStats, check_recording_path

__all__ = [
    "FORMAT_VERSION",
    "MIB",
    "TOPICS",
    "Damage",
    "FileSummary",
    "OdometryTrack",
    "RecordingError",
    "RecordingFullError",
    "RecordingReader",
    "RecordingWriter",
    "Recovery",
    "WriterStats",
    "check_recording_path",
    "is_recording",
    "recover",
]
