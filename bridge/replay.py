"""Reading recordings back: ``formation-bridge replay RUN.mcap`` (into the live view), and the rows and
configuration of a recording (``formation-bridge plot RUN.mcap``).

Every channel of the recording is advertised again with its own schema and encoding, and every
message is sent as it was recorded (same bytes, same log time), paced by its log time divided by
``--speed``: Foxglove shows the run as it went. The replay begins once a client subscribes (so the
start is not lost; ``--now`` to begin at once) and ends after the last message.
"""

from __future__ import annotations

import json
import struct
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, BinaryIO

import foxglove

from .config import Config, parse_config
from .config.loader import load_yaml

__all__ = ["Replay", "ReplayError", "recorded_config", "recorded_rows"]


class ReplayError(Exception):
    """A recording that cannot be replayed (missing, not an MCAP, no messages) or a bad ``--speed``."""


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
        try:
            self._reader = make_reader(self._file)
            summary = self._reader.get_summary()
        except (McapError, ValueError, EOFError, struct.error) as error:
            self._file.close()
            raise ReplayError(f"{path}: not a readable MCAP recording ({error})") from error
        if summary is None or not summary.channels:
            self._file.close()
            raise ReplayError(f"{path}: no channels (a recording cut short before it was closed?)")
        self.channels: dict[int, foxglove.Channel] = {}
        for channel_id, channel in summary.channels.items():
            recorded = summary.schemas.get(channel.schema_id)
            schema = None
            if recorded is not None:
                schema = foxglove.Schema(name=recorded.name, encoding=recorded.encoding, data=recorded.data)
            self.channels[channel_id] = foxglove.Channel(
                channel.topic, schema=schema, message_encoding=channel.message_encoding, context=context
            )
        stats = summary.statistics
        self.duration = (stats.message_end_time - stats.message_start_time) * 1e-9 if stats else 0.0
        """s from the first message to the last."""

    def messages(self) -> Iterator[tuple[int, int, bytes]]:
        """(channel id, log time ns, data) of every message in log-time order."""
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
            reader = make_reader(handle)
            for _schema, channel, message in reader.iter_messages(log_time_order=True):
                topic = channel.topic
                if topic.startswith("/robot/") and topic.endswith("/control"):
                    rows.append({"robot": topic[len("/robot/") : -len("/control")], **json.loads(message.data)})
    except OSError as error:
        raise ReplayError(f"{path}: cannot open the recording ({error.strerror or error})") from error
    except (McapError, ValueError, EOFError, struct.error) as error:
        raise ReplayError(f"{path}: not a readable MCAP recording ({error})") from error
    if not rows:
        raise ReplayError(f"{path}: no /robot/<id>/control messages to plot")
    return rows


def recorded_config(path: str | Path) -> Config | None:
    """The configuration a recording ran with (its ``configuration`` metadata), or None when it has none.

    Raises :class:`bridge.config.ConfigError` when the recorded configuration no longer loads, and
    :class:`ReplayError` when the file is not a readable recording.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        with open(path, "rb") as handle:
            records = {m.name: m.metadata for m in make_reader(handle).iter_metadata()}
    except OSError as error:
        raise ReplayError(f"{path}: cannot open the recording ({error.strerror or error})") from error
    except (McapError, ValueError, EOFError, struct.error) as error:
        raise ReplayError(f"{path}: not a readable MCAP recording ({error})") from error
    text = records.get("configuration", {}).get("yaml")
    if text is None:
        return None
    source = f"{path} (its configuration)"
    return parse_config(load_yaml(text, source), source)
