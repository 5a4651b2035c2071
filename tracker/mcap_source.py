"""A run's recorded camera images (``/camera/image`` of its ``run.mcap``) as a :class:`~tracker.sources.FrameSource`.

The bridge records the ceiling camera's frames as ``foxglove.CompressedImage`` (JPEG) messages
(``bridge.record``); :class:`McapFrames` gives them back, decoded, in log-time order, frame k
stamped ``start + t_k`` (``t_k`` its capture time minus the first's, ``start`` the clock's time at
the first ``read()``), paced at the recorded rate or as fast as asked: the tracker can be tuned
offline on what the camera saw (``formation-bridge --mock --camera-source RUN.mcap``).

The messages are protobuf; :func:`protobuf_fields` reads the wire format (no protobuf runtime needed).
"""

from __future__ import annotations

import struct
from pathlib import Path
from typing import BinaryIO

import cv2
import numpy as np

from khepera.clock import Clock

from .errors import TrackerError
from .sources import _Recording

__all__ = ["IMAGE_TOPIC", "McapFrames", "compressed_image", "double", "protobuf_fields"]

IMAGE_TOPIC = "/camera/image"
IMAGE_SCHEMA = "foxglove.CompressedImage"

Field = int | bytes
"""A protobuf field's raw value: an integer (varint) or bytes (length-delimited, fixed64, fixed32)."""


def _varint(data: bytes, at: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        if at >= len(data):
            raise ValueError("protobuf: truncated varint")
        byte = data[at]
        at += 1
        value |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return value, at
        shift += 7
        if shift > 63:
            raise ValueError("protobuf: varint longer than 10 bytes")


def protobuf_fields(data: bytes) -> dict[int, list[Field]]:
    """Field number → its values in order, from protobuf wire bytes (nested messages stay bytes).

    Raises ValueError for bytes that are not the wire format.
    """
    fields: dict[int, list[Field]] = {}
    at = 0
    while at < len(data):
        key, at = _varint(data, at)
        number, wire = key >> 3, key & 7
        value: Field
        if wire == 0:
            value, at = _varint(data, at)
        elif wire == 1:
            value, at = data[at : at + 8], at + 8
        elif wire == 2:
            size, at = _varint(data, at)
            value, at = data[at : at + size], at + size
        elif wire == 5:
            value, at = data[at : at + 4], at + 4
        else:
            raise ValueError(f"protobuf: wire type {wire} of field {number} is not supported")
        if at > len(data):
            raise ValueError(f"protobuf: field {number} runs past the end")
        fields.setdefault(number, []).append(value)
    return fields


def double(value: Field) -> float:
    """A fixed64 field's value as a float (a double field that is absent is 0)."""
    assert isinstance(value, bytes)
    return float(struct.unpack("<d", value)[0])


def compressed_image(data: bytes) -> tuple[float | None, bytes, str]:
    """A ``foxglove.CompressedImage``'s (capture time s or None, image bytes, format)."""
    fields = protobuf_fields(data)
    stamp = None
    if 1 in fields:
        time = protobuf_fields(bytes(fields[1][0]))
        sec, nsec = time.get(1, [0])[0], time.get(2, [0])[0]
        stamp = int(sec) + int(nsec) * 1e-9
    image = fields.get(2, [b""])[-1]
    fmt = fields.get(3, [b""])[-1]
    assert isinstance(image, bytes) and isinstance(fmt, bytes)
    return stamp, image, fmt.decode("utf-8", "replace")


class McapFrames(_Recording):
    """The camera images of an MCAP recording, frame by frame at their recorded capture times.

    Args:
        path: the ``run.mcap``.
        topic: the channel of ``foxglove.CompressedImage`` messages.
        clock: what frames are stamped on (default :class:`~khepera.clock.RealClock`).
        pace: True (default) returns frame k no earlier than ``start + t_k``; False returns every
            frame in order at once (offline re-tracking).

    Raises:
        TrackerError: no such file, not an MCAP, or no image on ``topic``.
    """

    def __init__(
        self, path: str | Path, topic: str = IMAGE_TOPIC, *, clock: Clock | None = None, pace: bool = True
    ) -> None:
        super().__init__(clock, pace)
        from mcap.exceptions import McapError
        from mcap.reader import make_reader

        self.path = Path(path)
        self.topic = topic
        try:
            self._file: BinaryIO | None = open(self.path, "rb")  # noqa: SIM115 (closed in close())
        except OSError as error:
            raise TrackerError(f"{path}: cannot open the recording ({error.strerror or error})") from error
        try:
            reader = make_reader(self._file)
            summary = reader.get_summary()
            topics = {c.topic for c in summary.channels.values()} if summary is not None else set()
            if topic not in topics:
                raise TrackerError(f"{path}: no {topic} channel (recorded without a camera, or camera_rate 0?)")
            self._messages = reader.iter_messages(topics=[topic], log_time_order=True)
        except (McapError, ValueError, EOFError, struct.error) as error:
            self.close()
            raise TrackerError(f"{path}: not a readable MCAP recording ({error})") from error
        except TrackerError:
            self.close()
            raise
        self._first: float | None = None

    def _next(self) -> tuple[np.ndarray, float] | None:
        for _schema, _channel, message in self._messages:
            try:
                stamp, data, _fmt = compressed_image(message.data)
            except ValueError as error:
                raise TrackerError(f"{self.path}: a {self.topic} message is not a CompressedImage ({error})") from error
            image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
            if image is None:
                raise TrackerError(f"{self.path}: a {self.topic} image at {message.log_time} ns cannot be decoded")
            captured = stamp if stamp is not None else message.log_time * 1e-9
            if self._first is None:
                self._first = captured
            return image, captured - self._first
        return None

    def close(self) -> None:
        super().close()
        if self._file is not None:
            file, self._file = self._file, None
            file.close()
