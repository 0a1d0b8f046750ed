"""The flight log's channels served live to Foxglove over a WebSocket (foxglove-sdk).

`FoxgloveSink` stands in for the MCAP writer under `MissionLog`, so Foxglove connected to
ws://HOST:PORT sees exactly the channels and schemas that run.mcap holds. It listens on
127.0.0.1 unless given another host. Log times are shifted to the wall clock of the start,
so Foxglove's live view orders them as it receives them.
"""

from __future__ import annotations

import time
from typing import Any

from urbansim.errors import ConfigError


class FoxgloveSink:
    """The subset of `mcap.writer.Writer` that `MissionLog` calls, over a foxglove-sdk server."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765) -> None:
        try:
            import foxglove
        except ImportError:
            raise ConfigError("foxglove", "serving live needs foxglove-sdk (pip install 'urbansim[live]')") from None
        self._foxglove = foxglove
        try:
            self.server = foxglove.start_server(name="urbansim", host=host, port=port)
        except Exception as exc:  # noqa: BLE001 - a port in use, a bad host: one line
            raise ConfigError("port", f"cannot serve on {host}:{port} ({exc})") from None
        self.port = self.server.port
        self._schemas: dict[int, Any] = {}
        self._channels: dict[int, Any] = {}
        self._offset = time.time_ns()

    def start(self, profile: str = "", library: str = "") -> None:
        pass

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        sid = len(self._schemas) + 1
        self._schemas[sid] = self._foxglove.Schema(name=name, encoding=encoding, data=data)
        return sid

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        cid = len(self._channels) + 1
        self._channels[cid] = self._foxglove.Channel(topic, schema=self._schemas[schema_id],
                                                     message_encoding=message_encoding)
        return cid

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int = 0,
                    sequence: int = 0) -> None:
        self._channels[channel_id].log(bytes(data), log_time=self._offset + int(log_time))

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        pass  # a live view has no file to hold it

    def add_attachment(self, log_time: int, create_time: int, name: str, media_type: str, data: bytes) -> None:
        pass

    def finish(self) -> None:
        pass

    def stop(self) -> None:
        for channel in self._channels.values():
            channel.close()
        self.server.stop()
