"""Reads a Botronka MCAP recording with the PyPI `mcap` package and validates every message
against its channel's JSON Schema with the PyPI `jsonschema` package: readers nobody here wrote.

Prints one JSON object: {"channels": {topic: {"schema": name, "schema_encoding": ...,
"message_encoding": ..., "messages": n}}, "messages": n, "invalid": [...], "profile": ...}.
Exits 1 when a message is not valid against its schema.
"""

import json
import sys

import jsonschema
from mcap.reader import make_reader


def main(path):
    channels = {}
    validators = {}
    invalid = []
    total = 0
    with open(path, "rb") as stream:
        reader = make_reader(stream)
        header = reader.get_header()
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            total += 1
            entry = channels.setdefault(
                channel.topic,
                {
                    "schema": schema.name if schema else None,
                    "schema_encoding": schema.encoding if schema else None,
                    "message_encoding": channel.message_encoding,
                    "messages": 0,
                },
            )
            entry["messages"] += 1
            if schema.id not in validators:
                document = json.loads(schema.data)
                validators[schema.id] = jsonschema.validators.validator_for(document)(document)
            instance = json.loads(message.data)
            errors = [error.message for error in validators[schema.id].iter_errors(instance)]
            if errors:
                invalid.append({"topic": channel.topic, "sequence": message.sequence, "errors": errors[:3]})
        summary = reader.get_summary()
        counted = summary.statistics.message_count if summary and summary.statistics else None
    print(json.dumps({
        "profile": header.profile,
        "library": header.library,
        "channels": channels,
        "messages": total,
        "summary_message_count": counted,
        "invalid": invalid[:10],
    }))
    return 1 if invalid else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
