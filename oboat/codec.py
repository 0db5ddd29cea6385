"""MessagePack encoding of the message catalogue; encoders/decoders built once."""

from __future__ import annotations

import functools
from typing import Any

import msgspec

from .messages import AnyMessage, Message

_ENCODER = msgspec.msgpack.Encoder()

#: Media type put in the Zenoh encoding; the schema part names the message type.
MEDIA_TYPE = "application/msgpack"


def encode(msg: Message) -> bytes:
    """Encode a message to MessagePack bytes."""
    return _ENCODER.encode(msg)


@functools.lru_cache(maxsize=None)
def decoder(typ: Any = AnyMessage) -> msgspec.msgpack.Decoder:
    """The (cached) decoder for a message type, a Union of them, or any message."""
    return msgspec.msgpack.Decoder(typ)


def decode(data: bytes, typ: Any = AnyMessage) -> Any:
    """Decode bytes into ``typ``; raises ``msgspec.DecodeError`` / ``ValidationError``."""
    return decoder(typ).decode(data)


def encoding_name(typ: type) -> str:
    """The Zenoh encoding string for a message type: ``application/msgpack;GpsFix``."""
    return f"{MEDIA_TYPE};{typ.__name__}"
