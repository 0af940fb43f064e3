"""Reads a visa-runtime MCAP log with the `mcap` Python package (an independent reader).

Usage: python3 read_mcap.py LOG.mcap
Prints one JSON object: message counts per topic, the run metadata keys, the first state
message's valve angle, and the messages that do not validate against their channel's JSON
schema (checked with the `jsonschema` package, another independent implementation).
"""
import json
import sys

import jsonschema
from mcap.reader import make_reader

counts = {}
first_state = None
invalid = []
validators = {}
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
        if schema.id not in validators:
            spec = json.loads(schema.data)
            jsonschema.validators.validator_for(spec).check_schema(spec)
            validators[schema.id] = jsonschema.validators.validator_for(spec)(spec)
        for error in validators[schema.id].iter_errors(json.loads(message.data)):
            invalid.append(f"{channel.topic}: {error.message}")
valve = first_state["valve"] if first_state else None
print(json.dumps({"counts": counts, "metadata": sorted(metadata), "valve": valve, "invalid": invalid[:5]}))
