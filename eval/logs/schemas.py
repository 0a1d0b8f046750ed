"""Foxglove's published protobuf schemas, registered once per MCAP file.

Every channel but `/metrics` carries a message of `foxglove-schemas-protobuf`; the schema
record holds the message's whole FileDescriptorSet, so Foxglove (or any protobuf reader)
decodes the file with nothing else installed. Foxglove publishes no scalar message, so the
metrics go as JSON under a JSON Schema, which Foxglove's Plot panel reads as well.
"""

from __future__ import annotations

import json
from typing import Any

from google.protobuf import descriptor_pb2
from google.protobuf.descriptor import FileDescriptor

METRICS_SCHEMA_NAME = "urbansim.Metrics"


def file_descriptor_set(descriptor: Any) -> bytes:
    """The serialised FileDescriptorSet of a message type and everything it imports."""
    files = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: FileDescriptor) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        proto = descriptor_pb2.FileDescriptorProto()
        fd.CopyToProto(proto)
        files.file.append(proto)

    add(descriptor.file)
    return files.SerializeToString()


def metrics_json_schema(names: list[str]) -> bytes:
    """JSON Schema of one `/metrics` message: the time-series row's scalars (null: not yet defined)."""
    props = {name: {"type": ["number", "null"]} for name in names}
    return json.dumps({"title": METRICS_SCHEMA_NAME, "type": "object", "properties": props}).encode()
