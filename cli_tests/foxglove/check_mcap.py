"""Reads an MCAP file that `vlaguard recording export` wrote with the MCAP
project's own Python reader (`mcap`, `mcap-protobuf-support`): every channel
must have a schema, and every message must parse under it (protobuf through
the schema's descriptor set, JSON against the JSON schema's required fields
and types). Prints one JSON line: per topic, its schema and message count;
exits 1 on the first channel or message that does not hold.

    PYTHONPATH=.deps/py-view python3 cli_tests/foxglove/check_mcap.py VIEW.mcap
"""

import json
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

JSON_TYPES = {"integer": int, "number": (int, float), "string": str, "boolean": bool, "object": dict, "array": list}


def fail(why):
    print(json.dumps({"error": why}))
    sys.exit(1)


def check_json(topic, schema, value):
    for field in schema.get("required", []):
        if field not in value:
            fail(f"{topic}: a message lacks the required field {field!r}")
    for field, spec in schema.get("properties", {}).items():
        if field in value and "type" in spec:
            want = JSON_TYPES[spec["type"]]
            if isinstance(value[field], bool) and spec["type"] in ("integer", "number"):
                fail(f"{topic}: {field} is a boolean, not a {spec['type']}")
            if not isinstance(value[field], want):
                fail(f"{topic}: {field} is {type(value[field]).__name__}, not {spec['type']}")
            if "enum" in spec and value[field] not in spec["enum"]:
                fail(f"{topic}: {field} = {value[field]!r} is not one of {spec['enum']}")


def main(path):
    topics = {}
    protobuf = DecoderFactory()
    decoders = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        if summary is None:
            fail("no summary section: the file was not finished")
        for channel in summary.channels.values():
            schema = summary.schemas.get(channel.schema_id)
            if schema is None:
                fail(f"channel {channel.topic} has no schema")
            topics[channel.topic] = {"schema": schema.name, "encoding": channel.message_encoding, "messages": 0}
        for schema, channel, message in reader.iter_messages():
            topic = channel.topic
            if channel.message_encoding == "protobuf":
                if channel.id not in decoders:
                    decoders[channel.id] = protobuf.decoder_for(channel.message_encoding, schema)
                    if decoders[channel.id] is None:
                        fail(f"{topic}: no protobuf decoder for schema {schema.name}")
                decoded = decoders[channel.id](message.data)
                if schema.name == "foxglove.RawImage":
                    step_ok = decoded.step == decoded.width * 3 and len(decoded.data) == decoded.step * decoded.height
                    if decoded.encoding != "rgb8" or not step_ok:
                        fail(f"{topic}: an image of {decoded.width}x{decoded.height} {decoded.encoding} holds {len(decoded.data)} bytes")
            elif channel.message_encoding == "json":
                check_json(topic, json.loads(schema.data), json.loads(message.data))
            else:
                fail(f"{topic}: message encoding {channel.message_encoding!r} has no reader here")
            topics[topic]["messages"] += 1
    print(json.dumps({"topics": topics}))


if __name__ == "__main__":
    main(sys.argv[1])
