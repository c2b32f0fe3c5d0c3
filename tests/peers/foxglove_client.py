"""A client of the Foxglove WebSocket protocol, on the PyPI `websockets` package, that watches a
live Botronka: it connects offering the protocol's subprotocol, reads the server's info and its
advertised channels, subscribes to some topics, and counts the messages each brings, validating
each against its channel's JSON Schema (the PyPI `jsonschema` package).

    foxglove_client.py URL SECONDS TOPIC...     (TOPIC `*`: every advertised channel)

Connects as soon as the server listens (it retries for SECONDS), then listens until every topic
has brought a message and SECONDS have passed since connecting, or twice SECONDS overall. Prints
one JSON object: {"subprotocol", "server", "advertised": {topic: schema name}, "received":
{topic: n}, "first": {topic: message}, "last": {topic: message}, "invalid": [...]}.
"""

import asyncio
import json
import struct
import sys
import time

import jsonschema
import websockets

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01


async def connect(url, patience):
    deadline = time.monotonic() + patience
    while True:
        try:
            return await websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=None)
        except (OSError, websockets.exceptions.InvalidHandshake):
            if time.monotonic() > deadline:
                raise
            await asyncio.sleep(0.2)


async def watch(url, seconds, topics):
    started = time.monotonic()
    report = {"server": None, "advertised": {}, "received": {}, "first": {}, "last": {}, "invalid": []}
    async with await connect(url, seconds) as socket:
        report["subprotocol"] = socket.subprotocol
        connected = time.monotonic()
        channels, validators, subscribed = {}, {}, {}
        while True:
            now = time.monotonic()
            received = report["received"]
            done = now - connected >= seconds and all(received.get(topic) for topic in topics if topic != "*")
            if done or now - started >= 2 * seconds:
                break
            try:
                frame = await asyncio.wait_for(socket.recv(), timeout=0.5)
            except asyncio.TimeoutError:
                continue
            if isinstance(frame, str):
                message = json.loads(frame)
                if message["op"] == "serverInfo":
                    report["server"] = message["name"]
                elif message["op"] == "advertise":
                    wanted = []
                    for channel in message["channels"]:
                        channels[channel["id"]] = channel
                        report["advertised"][channel["topic"]] = channel["schemaName"]
                        if channel["topic"] in topics or "*" in topics:
                            subscription = len(subscribed) + 1
                            subscribed[subscription] = channel
                            validators[subscription] = jsonschema.Draft202012Validator(json.loads(channel["schema"]))
                            wanted.append({"id": subscription, "channelId": channel["id"]})
                    if wanted:
                        await socket.send(json.dumps({"op": "subscribe", "subscriptions": wanted}))
                continue
            if frame[0] != MESSAGE_DATA:
                continue
            subscription, _log_time = struct.unpack_from("<IQ", frame, 1)
            channel = subscribed[subscription]
            payload = json.loads(frame[13:])
            topic = channel["topic"]
            report["received"][topic] = report["received"].get(topic, 0) + 1
            report["first"].setdefault(topic, payload)
            report["last"][topic] = payload
            for error in validators[subscription].iter_errors(payload):
                report["invalid"].append({"topic": topic, "error": error.message})
    return report


def main(url, seconds, *topics):
    report = asyncio.run(watch(url, float(seconds), list(topics)))
    json.dump(report, sys.stdout)
    sys.stdout.write("\n")
    return 1 if report["invalid"] else 0


if __name__ == "__main__":
    sys.exit(main(*sys.argv[1:]))
