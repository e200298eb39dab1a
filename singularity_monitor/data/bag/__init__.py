"""rosbag2-compatible MCAP bags without rclpy.

The files written here are what ``ros2 bag record -s mcap`` (Jazzy) writes: a bag directory
holding ``<dirname>_0.mcap`` (profile ``ros2``, schema encoding ``ros2msg`` with the full
message definition text rosbag2 builds, message encoding ``cdr``, channel metadata
``offered_qos_profiles``) and a ``metadata.yaml`` (``rosbag2_bagfile_information`` version 9).
``ros2 bag info/play``, Foxglove and ``rosbags`` open them.

Crash safety: messages are gathered in MCAP chunks; a chunk is compressed and handed to the
operating system (one ``os.write`` per record, no user-space buffering) as soon as it holds
``chunk_size`` bytes or its oldest message is ``chunk_interval_s`` old, whichever comes first.
A writer killed with SIGKILL therefore loses at most the open chunk: by default at most ~1 s
of data (a 1 kHz ``JointState`` stream fills ~0.35 MB/s, below the 768 KiB size limit, so the
time limit decides). :class:`BagReader` reads such a file up to its last complete chunk.

This module must not import rclpy: offline tools (analysis, benchmarks, tests) use it without
a ROS graph. CDR bytes come either from ``rclpy.serialization.serialize_message`` (live nodes)
or from :func:`encode` (mcap_ros2's pure-Python CDR encoder, driven by the same definitions).

Modules: :mod:`.msgdef` (message definitions), :mod:`.qos` (offered_qos_profiles YAML),
:mod:`.codec` (CDR without rclpy), :mod:`.writer` (BagWriter), :mod:`.reader` (BagReader),
:mod:`.scan` (the compiled chunk-record scanner the reader uses).
"""
from singularity_monitor.data.bag.batch import BagStorage, MessageBatch, ReadReport
from singularity_monitor.data.bag.chunk_ranges import ChunkInfo, clean_boundaries
from singularity_monitor.data.bag.codec import encode
from singularity_monitor.data.bag.common import (
                                                 DEFAULT_CHUNK_INTERVAL_S,
                                                 DEFAULT_CHUNK_SIZE,
                                                 BagError,
)
from singularity_monitor.data.bag.msgdef import message_definition
from singularity_monitor.data.bag.qos import normalize_qos, qos_profiles_yaml
from singularity_monitor.data.bag.reader import BagReader
from singularity_monitor.data.bag.writer import BagWriter

__all__ = [
    "BagError",
    "BagReader",
    "BagStorage",
    "ChunkInfo",
    "clean_boundaries",
    "MessageBatch",
    "BagWriter",
    "ReadReport",
    "DEFAULT_CHUNK_SIZE",
    "DEFAULT_CHUNK_INTERVAL_S",
    "encode",
    "message_definition",
    "normalize_qos",
    "qos_profiles_yaml",
]
