"""Constants and the error type shared by the bag writer and reader."""
MCAP_MAGIC = b"\x89MCAP0\r\n"
DELIMITER = "=" * 80 + "\n"
DEFAULT_CHUNK_SIZE = 768 * 1024          # bytes of uncompressed records (rosbag2/libmcap default)
DEFAULT_CHUNK_INTERVAL_S = 1.0           # a chunk is closed when its oldest message is this old
DURATION_INFINITE_NS = 2**63 - 1         # RMW_DURATION_INFINITE = {9223372036 s, 854775807 ns}


class BagError(Exception):
    """A bag cannot be written or read; the message is one line meant for the user."""
