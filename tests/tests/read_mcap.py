"""Reads a visa-runtime MCAP log with the `mcap` Python package (an independent reader).

Usage: python3 read_mcap.py LOG.mcap
Prints one JSON object: message counts per topic, the run metadata keys, and the first
state message's valve angle.
"""
import json
import sys

from mcap.reader import make_reader

counts = {}
first_state = None
with open(sys.argv[1], "rb") as f:
    reader = make_reader(f)
    metadata = {}
    for m in reader.iter_metadata():
        metadata.update(m.metadata)
    for schema, channel, message in reader.iter_messages():
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
        if channel.topic == "/dclaw/state" and first_state is None:
            first_state = json.loads(message.data)
        assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
print(json.dumps({"counts": counts, "metadata": sorted(metadata), "valve": first_state["valve"]}))
