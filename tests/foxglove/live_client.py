#!/usr/bin/env python3
"""A viewer of scantag's live sink that shares no code with it (#17): a plain
WebSocket client (`websockets`) speaking the Foxglove WebSocket protocol
(subprotocol `foxglove.sdk.v1`: JSON `serverInfo`/`advertise` text frames,
JSON `subscribe`, binary message-data frames: opcode 0x01, subscription id
u32, log time u64, payload, little-endian). Protobuf payloads are decoded
with the descriptors the server advertises (`google.protobuf`), JSON ones
with `json` and validated against docs/tag.schema.json.

Checks, beyond decoding every message:
- tags validate and arrive in order (sequence numbers increasing);
- `/world/points` clouds are x, y, z float32 in frame `world`, finite, and
  hold the tag's `points_out` points (same log time);
- `/tf` transforms rebuild the expected extrinsics (1e-6; translation 1e-9);
- each `/ID/depth` image equals, byte for byte, the image of the recording
  it came from at the same log time (read with the `mcap` reader), and each
  calibration's K equals the recording's.

    python3 tests/foxglove/live_client.py --url ws://127.0.0.1:PORT --frames N \
        [--recording ID=PATH ...] [--extrinsic ID=a,b,...(16)] [--timeout S] [--stall S]

Expected transforms: each recording's declared extrinsic, unless
--extrinsic gives the pipeline file's for that sensor.

Prints a JSON summary (counts per topic, tags' sequence numbers) on stdout;
exits 1 with the reason on stderr when a check fails.
"""
import argparse
import asyncio
import base64
import json
import math
import os
import struct
import sys

try:
    import websockets
    import jsonschema
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory
except ImportError as e:
    print(f"FAIL: pip install websockets jsonschema protobuf mcap mcap-protobuf-support ({e})",
          file=sys.stderr)
    sys.exit(1)

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
with open(os.path.join(ROOT, "docs", "tag.schema.json")) as f:
    TAG = jsonschema.Draft202012Validator(json.load(f))
FLOAT32 = 7  # foxglove.PackedElementField.NumericType.FLOAT32


def fail(msg):
    print(f"FAIL: {msg}", file=sys.stderr)
    sys.exit(1)


def message_class(schema_name, schema_b64):
    """The protobuf class of `schema_name` from an advertised FileDescriptorSet."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    while pending:  # add each file once its dependencies are in
        left = []
        for f in pending:
            try:
                pool.Add(f)
            except TypeError:
                left.append(f)
        if len(left) == len(pending):
            fail(f"{schema_name}: unresolvable descriptor set")
        pending = left
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


def rotation(q):
    x, y, z, w = q.x, q.y, q.z, q.w
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]


def declared_extrinsics(paths):
    """{sensor: the world ← sensor extrinsic its recording declares}."""
    out = {}
    for sensor, path in paths.items():
        with open(path, "rb") as f:
            for m in make_reader(f).iter_metadata():
                if m.name == "scantag.sensor":
                    meta = json.loads(m.metadata["sensor"])
                    if meta["id"] == sensor:
                        out[sensor] = meta["extrinsic"]
    return out


def recorded_images(paths):
    """{(sensor, log_time): (depth bytes, K)} from the recordings."""
    out = {}
    for sensor, path in paths.items():
        k = None
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            topics = [f"/{sensor}/calibration", f"/{sensor}/depth"]
            for _, channel, message, proto in reader.iter_decoded_messages(topics=topics):
                if channel.topic == f"/{sensor}/calibration":
                    k = list(proto.K)
                elif channel.topic == f"/{sensor}/depth":
                    out[(sensor, message.log_time)] = (bytes(proto.data), k)
    return out


async def watch(args, extrinsics, recorded):
    deadline = asyncio.get_event_loop().time() + args.timeout
    while True:  # the pipeline may still be starting
        try:
            ws = await websockets.connect(args.url, subprotocols=["foxglove.sdk.v1"],
                                          max_size=None, open_timeout=5)
            break
        except (OSError, websockets.exceptions.InvalidHandshake):
            if asyncio.get_event_loop().time() > deadline:
                fail(f"could not connect to {args.url}")
            await asyncio.sleep(0.1)
    if ws.subprotocol != "foxglove.sdk.v1":
        fail(f"server chose subprotocol {ws.subprotocol!r}")
    channels, subs = {}, {}
    counts, seqs, points_at, tag_points = {}, [], {}, {}
    transforms = {}
    depth_checked = 0
    next_sub = 1
    server_name = None
    async with ws:
        while len(seqs) < args.frames:
            left = deadline - asyncio.get_event_loop().time()
            if left <= 0:
                fail(f"timed out with {len(seqs)} of {args.frames} tags; counts {counts}")
            try:
                raw = await asyncio.wait_for(ws.recv(), timeout=left)
            except websockets.exceptions.ConnectionClosed:
                fail(f"server closed with {len(seqs)} of {args.frames} tags; counts {counts}")
            if isinstance(raw, str):
                msg = json.loads(raw)
                if msg["op"] == "serverInfo":
                    server_name = msg.get("name")
                elif msg["op"] == "advertise":
                    new = []
                    for ch in msg["channels"]:
                        if ch["encoding"] == "protobuf":
                            decode = message_class(ch["schemaName"], ch["schema"])
                        elif ch["encoding"] == "json":
                            if ch.get("schemaEncoding") != "jsonschema" or json.loads(ch["schema"]) != TAG.schema:
                                fail(f"{ch['topic']}: not the published tag schema")
                            decode = None
                        else:
                            fail(f"{ch['topic']}: unexpected encoding {ch['encoding']}")
                        channels[ch["id"]] = (ch["topic"], decode)
                        subs[next_sub] = ch["id"]
                        new.append({"id": next_sub, "channelId": ch["id"]})
                        next_sub += 1
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                    if args.stall:
                        # A viewer that stops reading: the server's queue for
                        # it fills; the pipeline must not notice.
                        await asyncio.sleep(args.stall)
                        return {"stalled_s": args.stall}
                continue
            if raw[0] != 0x01:
                continue  # time, service responses: not used here
            sub, log_time = struct.unpack_from("<IQ", raw, 1)
            payload = raw[13:]
            topic, decode = channels[subs[sub]]
            counts[topic] = counts.get(topic, 0) + 1
            if decode is None:
                tag = json.loads(payload)
                errors = sorted(TAG.iter_errors(tag), key=lambda e: e.path)
                if errors:
                    fail(f"tag {tag.get('seq')}: {errors[0].message}")
                if seqs and tag["seq"] <= seqs[-1]:
                    fail(f"tag {tag['seq']} after {seqs[-1]}: out of order")
                if tag["stamp_ns"] != log_time:
                    fail(f"tag {tag['seq']}: log time {log_time} != stamp {tag['stamp_ns']}")
                seqs.append(tag["seq"])
                tag_points[log_time] = tag["points_out"]
                continue
            m = decode.FromString(payload)
            if topic == "/world/points":
                if m.frame_id != "world" or m.point_stride != 12:
                    fail(f"cloud frame {m.frame_id!r}, stride {m.point_stride}")
                if [(f.name, f.offset, f.type) for f in m.fields] != [
                        ("x", 0, FLOAT32), ("y", 4, FLOAT32), ("z", 8, FLOAT32)]:
                    fail(f"cloud fields {m.fields}")
                if len(m.data) % 12:
                    fail("cloud data not a whole number of points")
                xyz = struct.unpack(f"<{len(m.data) // 4}f", m.data)
                if not all(math.isfinite(v) for v in xyz):
                    fail("cloud holds a non-finite coordinate")
                points_at[log_time] = len(m.data) // 12
            elif topic == "/tf":
                if m.parent_frame_id != "world":
                    fail(f"transform parent {m.parent_frame_id!r}")
                transforms[m.child_frame_id] = m
            elif topic.endswith("/depth"):
                sensor = topic.split("/")[1]
                if m.encoding != "16UC1" or m.step != 2 * m.width or len(m.data) != m.step * m.height:
                    fail(f"{topic}: {m.encoding} {m.width}x{m.height} step {m.step}, {len(m.data)} B")
                if m.frame_id != sensor:
                    fail(f"{topic}: frame {m.frame_id!r}")
                want = recorded.get((sensor, log_time))
                if sensor in args.recording_ids:
                    if want is None:
                        fail(f"{topic}: no recorded image at {log_time}")
                    if bytes(m.data) != want[0]:
                        fail(f"{topic} at {log_time}: differs from the recording")
                    depth_checked += 1
            elif topic.endswith("/calibration"):
                sensor = topic.split("/")[1]
                ks = {tuple(k) for (s, _), (_, k) in recorded.items() if s == sensor}
                if sensor in args.recording_ids and {tuple(m.K)} != ks:
                    fail(f"{topic}: K {list(m.K)} vs recorded {ks}")
    for t, n in tag_points.items():
        if t in points_at and points_at[t] != n:
            fail(f"cloud at {t}: {points_at[t]} points, tag says {n}")
    for sensor, e in extrinsics.items():
        if sensor not in transforms:
            fail(f"no transform for {sensor}")
        m = transforms[sensor]
        r = rotation(m.rotation)
        for i in range(3):
            for j in range(3):
                if abs(r[i][j] - e[4 * i + j]) > 1e-6:
                    fail(f"{sensor}: rotation [{i}][{j}] {r[i][j]} vs {e[4 * i + j]}")
        t = (m.translation.x, m.translation.y, m.translation.z)
        if any(abs(a - b) > 1e-9 for a, b in zip(t, (e[3], e[7], e[11]))):
            fail(f"{sensor}: translation {t}")
    return {
        "server": server_name,
        "counts": counts,
        "seqs": seqs,
        "clouds_matched": sum(1 for t in tag_points if t in points_at),
        "depth_checked": depth_checked,
        "transforms": sorted(transforms),
    }


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--url", required=True)
    p.add_argument("--frames", type=int, required=True)
    p.add_argument("--recording", action="append", default=[])
    p.add_argument("--extrinsic", action="append", default=[])
    p.add_argument("--timeout", type=float, default=60)
    p.add_argument("--stall", type=float, default=0,
                   help="subscribe, then read nothing for this many seconds")
    args = p.parse_args()
    recordings = dict(r.split("=", 1) for r in args.recording)
    args.recording_ids = set(recordings)
    # The pipeline file's extrinsics (--extrinsic) override the recordings'.
    extrinsics = declared_extrinsics(recordings)
    for e in args.extrinsic:
        sensor, vals = e.split("=", 1)
        extrinsics[sensor] = [float(v) for v in vals.split(",")]
        if len(extrinsics[sensor]) != 16:
            fail(f"--extrinsic {sensor}: 16 numbers")
    summary = asyncio.run(watch(args, extrinsics, recorded_images(recordings)))
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
