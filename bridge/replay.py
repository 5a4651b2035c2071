"""Reading recordings back: ``formation-bridge replay RUN.mcap`` (into the live view), and the rows and
configuration of a recording (``formation-bridge plot RUN.mcap``).

Every channel of the recording is advertised again with its own schema and encoding, and every
message is sent as it was recorded (same bytes, same log time), paced by its log time divided by
``--speed``: Foxglove shows the run as it went. The replay begins once a client subscribes (so the
start is not lost; ``--now`` to begin at once) and ends after the last message.
"""

from __future__ import annotations

import json
import logging
import struct
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import foxglove

from .config import Config, parse_config
from .config.loader import load_yaml

__all__ = ["Replay", "ReplayError", "recorded_config", "recorded_rows"]

log = logging.getLogger(__name__)


class ReplayError(Exception):
    """A recording that cannot be replayed (missing, not an MCAP, no messages) or a bad ``--speed``."""


@dataclass
class _Salvage:
    """What a recording cut short (its writer killed before it wrote the summary) holds whole:
    schemas and channels by id, metadata by name, messages in log-time order, and why it stopped."""

    schemas: dict[int, Any] = field(default_factory=dict)
    channels: dict[int, Any] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    messages: list[Any] = field(default_factory=list)
    stopped: str = ""

    def note(self, path: str | Path) -> str:
        """The warning a reader of the salvage prints: what was kept, and why the rest is not."""
        span = (self.messages[-1].log_time - self.messages[0].log_time) * 1e-9 if self.messages else 0.0
        return (
            f"{path}: the recording is cut short (its run was killed, or its disk full, before the file was "
            f"closed: {self.stopped}); "
            f"read the {len(self.messages)} messages written whole before that, {span:.1f} s"
        )


def _salvage(handle: BinaryIO) -> _Salvage:
    """Read ``handle`` from its start record by record, as far as the records are whole
    (:class:`tracker.mcap_source.WholeRecords`: a bridge killed by SIGKILL or a power cut leaves its
    ``run.mcap`` without the summary and the footer that the indexed reader needs, docs/recording.md)."""
    from mcap.records import Channel, Message, Metadata, Schema

    from tracker.mcap_source import WholeRecords

    found = _Salvage()
    records = WholeRecords(handle)
    for record in records:
        if isinstance(record, Message):
            found.messages.append(record)
        elif isinstance(record, Channel):
            found.channels[record.id] = record
        elif isinstance(record, Schema):
            found.schemas[record.id] = record
        elif isinstance(record, Metadata):
            found.metadata[record.name] = dict(record.metadata)
    found.stopped = records.stopped
    found.messages.sort(key=lambda message: message.log_time)
    return found


def _whole(handle: BinaryIO, path: str | Path, error: Exception, *, metadata_enough: bool = False) -> _Salvage:
    """What is whole in a recording the indexed reader refused with ``error`` (:func:`_salvage`).

    Raises :class:`ReplayError` when that is no message (nor metadata, with ``metadata_enough``).
    """
    from tracker.mcap_source import mcap_error

    found = _salvage(handle)
    if not found.messages and not (metadata_enough and found.metadata):
        raise ReplayError(f"{path}: not a readable MCAP recording ({mcap_error(error)})") from error
    return found


class Replay:
    """The channels of the recording at ``path``, re-created in ``context``; :meth:`play` sends its messages.

    Raises :class:`ReplayError` when the file cannot be read as an MCAP recording.
    """

    def __init__(self, path: str | Path, context: foxglove.Context) -> None:
        from mcap.exceptions import McapError
        from mcap.reader import make_reader

        self.path = Path(path)
        try:
            self._file: BinaryIO = open(self.path, "rb")  # noqa: SIM115 (closed in close())
        except OSError as error:
            raise ReplayError(f"{path}: cannot open the recording ({error.strerror or error})") from error
        self._salvage: _Salvage | None = None
        """A recording cut short: its whole messages, read at once (no index to seek by)."""
        self.cut_short = ""
        """Empty, or the warning that the recording is cut short and what of it is replayed."""
        try:
            self._reader = make_reader(self._file)
            summary = self._reader.get_summary()
            if summary is None:
                raise McapError("no summary section")
            schemas, channels = summary.schemas, summary.channels
            stats = summary.statistics
            self.duration = (stats.message_end_time - stats.message_start_time) * 1e-9 if stats else 0.0
            """s from the first message to the last."""
        except (McapError, ValueError, EOFError, struct.error) as error:
            try:
                self._salvage = _whole(self._file, path, error)
            except ReplayError:
                self._file.close()
                raise
            self.cut_short = self._salvage.note(path)
            schemas, channels = self._salvage.schemas, self._salvage.channels
            messages = self._salvage.messages
            self.duration = (messages[-1].log_time - messages[0].log_time) * 1e-9
        if not channels:
            self._file.close()
            raise ReplayError(f"{path}: no channels (a recording cut short before it was closed?)")
        self.channels: dict[int, foxglove.Channel] = {}
        for channel_id, channel in channels.items():
            recorded = schemas.get(channel.schema_id)
            schema = None
            if recorded is not None:
                schema = foxglove.Schema(name=recorded.name, encoding=recorded.encoding, data=recorded.data)
            self.channels[channel_id] = foxglove.Channel(
                channel.topic, schema=schema, message_encoding=channel.message_encoding, context=context
            )

    def messages(self) -> Iterator[tuple[int, int, bytes]]:
        """(channel id, log time ns, data) of every message in log-time order."""
        if self._salvage is not None:
            for message in self._salvage.messages:
                if message.channel_id in self.channels:
                    yield message.channel_id, message.log_time, message.data
            return
        for _schema, channel, message in self._reader.iter_messages(log_time_order=True):
            yield channel.id, message.log_time, message.data

    def play(
        self,
        speed: float = 1.0,
        *,
        sleep: Callable[[float], None] = time.sleep,
        clock: Callable[[], float] = time.monotonic,
    ) -> int:
        """Send every message at its log time / ``speed`` after the first (``speed`` inf: at once); how many."""
        if not speed > 0:
            raise ReplayError(f"--speed must be > 0, got {speed}")
        start: float | None = None
        first = 0
        count = 0
        for channel_id, log_time, data in self.messages():
            if start is None:
                start, first = clock(), log_time
            due = start + (log_time - first) * 1e-9 / speed
            wait = due - clock()
            if wait > 0:
                sleep(wait)
            self.channels[channel_id].log(data, log_time=log_time)
            count += 1
        return count

    def close(self) -> None:
        """Close the file and the channels; safe to call twice."""
        for channel in self.channels.values():
            channel.close()
        self.channels.clear()
        self._file.close()


def recorded_rows(path: str | Path) -> list[dict[str, Any]]:
    """The log rows of a recording, from its ``/robot/<id>/control`` messages (with ``robot``), in log-time order.

    Raises :class:`ReplayError` when the file is not a readable recording or has no control messages.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    rows = []
    try:
        with open(path, "rb") as handle:
            try:
                reader = make_reader(handle)
                pairs = [
                    (c.topic, m.data) for _s, c, m in reader.iter_messages(log_time_order=True) if _control(c.topic)
                ]
            except (McapError, ValueError, EOFError, struct.error) as error:
                found = _whole(handle, path, error)
                log.warning("%s", found.note(path))
                topics = {channel_id: c.topic for channel_id, c in found.channels.items()}
                pairs = [
                    (topics[m.channel_id], m.data) for m in found.messages if _control(topics.get(m.channel_id, ""))
                ]
    except OSError as error:
        raise ReplayError(f"{path}: cannot open the recording ({error.strerror or error})") from error
    for topic, data in pairs:
        rows.append({"robot": topic[len("/robot/") : -len("/control")], **json.loads(data)})
    if not rows:
        raise ReplayError(f"{path}: no /robot/<id>/control messages to plot")
    return rows


def _control(topic: str) -> bool:
    """Whether ``topic`` is a robot's control rows (``/robot/<id>/control``)."""
    return topic.startswith("/robot/") and topic.endswith("/control")


def recorded_config(path: str | Path) -> Config | None:
    """The configuration a recording ran with (its ``configuration`` metadata), or None when it has none.

    Raises :class:`bridge.config.ConfigError` when the recorded configuration no longer loads, and
    :class:`ReplayError` when the file is not a readable recording.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as handle:
            try:
                records = {m.name: m.metadata for m in make_reader(handle).iter_metadata()}
            except (McapError, ValueError, EOFError, struct.error) as error:
                records = _whole(handle, path, error, metadata_enough=True).metadata  # written before any message
    except OSError as error:
        raise ReplayError(f"{path}: cannot open the recording ({error.strerror or error})") from error
    text = records.get("configuration", {}).get("yaml")
    if text is None:
        return None
    source = f"{path} (its configuration)"
    return parse_config(load_yaml(text, source), source)
