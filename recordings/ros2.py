"""CDR encoding and decoding of the format's ROS 2 messages (via mcap-ros2-support).

``mcap_ros2.writer.Writer`` neither lets us close a chunk per capture nor enables the
data-section CRC, so the segment writer drives ``mcap.writer.Writer`` itself and takes
its encoders from the same function ``mcap_ros2.writer.Writer`` uses. Decoding uses the
public :class:`mcap_ros2.decoder.DecoderFactory`.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

from mcap.records import Schema
from mcap_ros2._dynamic import serialize_dynamic
from mcap_ros2.decoder import DecoderFactory

from recordings.schemas import RosSchema

SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"

Encoder = Callable[[Any], bytes]
Decoder = Callable[[bytes], Any]


@functools.cache
def encoder_for(schema: RosSchema) -> Encoder:
    """CDR encoder of one of the format's message types (takes nested dicts)."""
    encoders = serialize_dynamic(schema.name, schema.text)
    return encoders[schema.name]


class Decoders:
    """Per-file cache of CDR decoders, keyed by the file's schema records."""

    def __init__(self) -> None:
        self._factory = DecoderFactory()

    def decoder(self, message_encoding: str, schema: Schema | None) -> Decoder | None:
        return self._factory.decoder_for(message_encoding, schema)
