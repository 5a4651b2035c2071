"""A run's recorded camera images (``/camera/image`` of its ``run.mcap``) as a :class:`~tracker.sources.FrameSource`.

The bridge records the ceiling camera's frames as ``foxglove.CompressedImage`` (JPEG) messages
(``bridge.record``); :class:`McapFrames` gives them back, decoded, in log-time order, frame k
stamped ``start + t_k`` (``t_k`` its capture time minus the first's, ``start`` the clock's time at
the first ``read()``), paced at the recorded rate or as fast as asked: the tracker can be tuned
offline on what the camera saw (``formation-bridge --mock --camera-source RUN.mcap``).

The messages are protobuf; :func:`protobuf_fields` reads the wire format (no protobuf runtime needed).
"""

from __future__ import annotations

import logging
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

import cv2
import numpy as np

from khepera.clock import Clock

from .errors import TrackerError
from .sources import _Recording

__all__ = ["IMAGE_TOPIC", "McapFrames", "WholeRecords", "compressed_image", "double", "mcap_error", "protobuf_fields"]

log = logging.getLogger(__name__)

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


def mcap_error(error: BaseException) -> str:
    """An mcap reader's exception as text, or what its type means when it has none (``EndOfFile``)."""
    from mcap.exceptions import EndOfFile

    if isinstance(error, EndOfFile):
        return "the file ends in the middle of a record"
    return str(error) or type(error).__name__


class WholeRecords:
    """The records of an MCAP file read from its start, as far as they are whole.

    A writer killed by SIGKILL or a power cut leaves the file without the summary and the footer
    that the indexed reader needs, and its last chunk unfinished; every chunk before is whole. The
    scan stops at the first record it cannot read, whatever the reason (a record's length past the
    end, a chunk that does not decompress); :attr:`stopped` then says why.
    """

    def __init__(self, handle: BinaryIO) -> None:
        self.handle = handle
        self.stopped = ""
        """Why the scan ended before the file's end ('' while it has not)."""

    def __iter__(self) -> Iterator[Any]:
        from mcap.stream_reader import StreamReader

        self.handle.seek(0)
        try:
            yield from StreamReader(self.handle).records
        except Exception as error:  # any unreadable record ends the scan: what came before is whole
            self.stopped = mcap_error(error)


def _image_rate(summary: Any, topic: str) -> float | None:
    """Images per second on ``topic``, from an MCAP summary's statistics: its images over the time
    the recording spans (None without statistics or with fewer than two images)."""
    stats = summary.statistics
    if stats is None:
        return None
    count = sum(stats.channel_message_counts.get(c.id, 0) for c in summary.channels.values() if c.topic == topic)
    span = (stats.message_end_time - stats.message_start_time) / 1e9
    return (count - 1) / span if count > 1 and span > 0 else None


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
            try:
                reader = make_reader(self._file)
                summary = reader.get_summary()
                if summary is None:
                    raise McapError("no summary section")
            except (McapError, ValueError, EOFError, struct.error) as error:
                self._messages: Iterator[Any] = self._cut_short(error)
            else:
                if topic not in {c.topic for c in summary.channels.values()}:
                    raise self._no_channel()
                self.rate = _image_rate(summary, topic)
                self._messages = (
                    message for _, _, message in reader.iter_messages(topics=[topic], log_time_order=True)
                )
        except TrackerError:
            self.close()
            raise
        self._first: float | None = None

    def _no_channel(self) -> TrackerError:
        return TrackerError(f"{self.path}: no {self.topic} channel (recorded without a camera, or camera_rate 0?)")

    def _cut_short(self, error: Exception) -> Iterator[Any]:
        """The images of a recording cut short (no summary to index it by), as far as it is whole: one
        scan for the channel, then the messages streamed in the order they were written."""
        from mcap.records import Channel, Message

        assert self._file is not None
        scan = WholeRecords(self._file)
        ids, images = set(), 0
        for record in scan:
            if isinstance(record, Channel) and record.topic == self.topic:
                ids.add(record.id)
            elif isinstance(record, Message) and record.channel_id in ids:
                images += 1
        if not images:
            if scan.stopped and not ids:
                raise TrackerError(f"{self.path}: not a readable MCAP recording ({mcap_error(error)})") from error
            raise self._no_channel()
        log.warning(
            "%s: the recording is cut short (its run was killed, or its disk full, before the file was closed: %s); "
            "using the %d camera images written whole before that",
            self.path,
            scan.stopped or mcap_error(error),
            images,
        )
        return (r for r in WholeRecords(self._file) if isinstance(r, Message) and r.channel_id in ids)

    def _next(self) -> tuple[np.ndarray, float] | None:
        for message in self._messages:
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
