"""The MCAP container as the recorder's writer thread writes it, through foxglove-sdk.

foxglove-sdk's MCAP writer (Rust, the maintained ``mcap`` crate) is the writer: issue 13
item 8 takes the fastest maintained writer unless ours is more than 1.5 times faster on
the recorder's stepped path, and ``python bench/bench_record.py`` measured ours (the
hand-written writer this replaced) at 1.4 times foxglove-sdk's there, ``mcap.Writer`` at
a third of it. What the file holds:

- a Header (library ``foxglove-sdk-python/<v> mcap-rust/<v>``), then the Metadata record
  ``hil.recording``, written and flushed before any message;
- compressed Chunks (zstd level 1, no extra threads; ``compression="none"`` leaves them
  uncompressed), each beginning with the Schema and Channel records of the channels it
  opens, so a file cut short still defines the channel of every message it keeps.
  Message Index records are left out by default (16 uncompressed bytes per message,
  twice what a compressed frame takes; readers find their time range through the chunk
  index); ``message_index=True`` writes them;
- on :meth:`McapWriter.finish`: Data End, the Summary (schemas, channels, statistics,
  chunk and metadata indexes, summary offsets) and the Footer.

Message fields the SDK sets: ``sequence`` counts each channel's messages from 1, and
``publish_time`` equals ``log_time`` (the SDK takes one time per message).
"""

from __future__ import annotations

import contextlib
import json
import time
from pathlib import Path

import foxglove
from foxglove.mcap import MCAPCompression, MCAPWriteOptions

COMPRESSIONS = ("zstd", "none")


@contextlib.contextmanager
def _io_errors():
    """The SDK's write failures (RuntimeError "FoxgloveError: ... I/O error") as the OSError
    they are, so the recorder answers a full disk the same way wherever it happens."""
    try:
        yield
    except RuntimeError as err:
        raise OSError(str(err)) from err


class McapWriter:
    """One MCAP file: schemas, channels, metadata records and messages (one thread only)."""

    def __init__(self, path: Path, compression: str, chunk_size: int, message_index: bool = False):
        if compression not in COMPRESSIONS:
            raise ValueError(
                f"unknown compression {compression!r}; accepted: {', '.join(COMPRESSIONS)}"
            )
        self._context = foxglove.Context()  # this file's channels only, not the global ones
        options = MCAPWriteOptions(
            compression=MCAPCompression.Zstd if compression == "zstd" else None,
            compression_level=1,
            compression_threads=0,
            chunk_size=chunk_size,
            emit_message_indexes=message_index,
        )
        with _io_errors():
            self._file = foxglove.open_mcap(
                path, allow_overwrite=True, context=self._context, writer_options=options
            )
        self._schemas: dict[str, foxglove.Schema] = {}
        self._log: dict[int, object] = {}  # channel ID -> its Channel.log
        self._channels: list[foxglove.Channel] = []
        #: monotonic time of the first message since the last flush (None: none since);
        #: the SDK closes chunks at ``chunk_size`` on its own, the recorder closes them by age
        self.unflushed_since: float | None = None

    def add_channel(self, channel_id: int, topic: str, schema_name: str, schema: dict) -> None:
        """A JSON channel; its Schema and Channel records precede its first message."""
        if schema_name not in self._schemas:
            self._schemas[schema_name] = foxglove.Schema(
                name=schema_name, encoding="jsonschema", data=json.dumps(schema, indent=1).encode()
            )
        channel = foxglove.Channel(
            topic, schema=self._schemas[schema_name], message_encoding="json", context=self._context
        )
        self._channels.append(channel)
        self._log[channel_id] = channel.log

    def add_message(self, channel_id: int, log_time_ns: int, payload: bytes) -> None:
        if self.unflushed_since is None:
            self.unflushed_since = time.monotonic()
        with _io_errors():
            self._log[channel_id](payload, log_time=log_time_ns)

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A Metadata record, after the open chunk (which is closed and flushed first)."""
        self.finish_chunk()
        with _io_errors():
            self._file.write_metadata(name, data)
            self._file.flush()

    def finish_chunk(self) -> None:
        """Close the open chunk, write it and flush it to the OS (what a SIGKILL keeps)."""
        with _io_errors():
            self._file.flush()
        self.unflushed_since = None

    def finish(self) -> None:
        """The summary and footer; the file is complete and closed."""
        for channel in self._channels:
            channel.close()
        with _io_errors():
            self._file.close()
