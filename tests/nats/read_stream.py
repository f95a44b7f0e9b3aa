#!/usr/bin/env python3
"""Reads every message of a JetStream stream with nats-py (an independent
client, not scantag's), validates each payload against a JSON Schema
(docs/tag.schema.json), and prints one JSON line per message:
{"stream_seq", "subject", "msg_id", "tag"}. Exits non-zero on the first
message that fails the schema, naming it. Used by tests/nats_sink.rs.

  python3 tests/nats/read_stream.py --url nats://127.0.0.1:4222 \
      --stream SCANTAG_TAGS --schema docs/tag.schema.json
"""
import argparse
import asyncio
import json
import sys

import jsonschema
import nats


async def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--stream", required=True)
    ap.add_argument("--schema", required=True)
    a = ap.parse_args()
    with open(a.schema) as f:
        schema = json.load(f)
    validator = jsonschema.Draft202012Validator(schema)
    nc = await nats.connect(a.url, connect_timeout=5, max_reconnect_attempts=1)
    try:
        js = nc.jetstream()
        info = await js.stream_info(a.stream)
        n = info.state.messages
        subjects = info.config.subjects or [">"]
        sub = await js.subscribe(subjects[0], stream=a.stream, ordered_consumer=True)
        for _ in range(n):
            m = await sub.next_msg(timeout=5)
            tag = json.loads(m.data)
            errors = sorted(validator.iter_errors(tag), key=lambda e: list(e.path))
            if errors:
                e = errors[0]
                print(f"{a.stream} #{m.metadata.sequence.stream} ({m.subject}): "
                      f"{'/'.join(map(str, e.path)) or '<root>'}: {e.message}", file=sys.stderr)
                return 1
            print(json.dumps({
                "stream_seq": m.metadata.sequence.stream,
                "subject": m.subject,
                "msg_id": (m.headers or {}).get("Nats-Msg-Id"),
                "tag": tag,
            }))
        await sub.unsubscribe()
    finally:
        await nc.close()
    return 0


if __name__ == "__main__":
    sys.exit(asyncio.run(main()))
