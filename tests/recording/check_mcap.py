#!/usr/bin/env python3
"""Our recordings open in the standard MCAP readers with the standard schemas
(issue #5): the `mcap` Python reader with `mcap-protobuf-support` decodes
every message with the schema stored in the file, and the values agree with
what scantag's own reader reports (counts, sizes, encodings). Ground-truth
messages (`/<sensor>/truth`) validate against docs/ground-truth.schema.json
(jsonschema, #14) and tags (`/tags`) against docs/tag.schema.json (#17).
With --published-schemas every JSON channel must also carry the published
schema itself as its MCAP schema, and every sensor a `/tf` transform
(recordings written since session 15; the shipped ones predate both).
Transforms that are there must equal the sensors' declared extrinsics.

    python3 tests/recording/check_mcap.py [--bin=B] [--published-schemas] recordings/*.mcap
"""
import json
import os
import subprocess
import sys

try:
    from mcap.reader import make_reader
    from mcap_protobuf.decoder import DecoderFactory
    import jsonschema
except ImportError as e:
    print(f"FAIL: pip install mcap mcap-protobuf-support jsonschema ({e})", file=sys.stderr)
    sys.exit(1)

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
with open(os.path.join(ROOT, "docs", "ground-truth.schema.json")) as f:
    TRUTH_SCHEMA = json.load(f)
with open(os.path.join(ROOT, "docs", "tag.schema.json")) as f:
    TAG_SCHEMA = json.load(f)
TRUTH = jsonschema.Draft202012Validator(TRUTH_SCHEMA)
TAG = jsonschema.Draft202012Validator(TAG_SCHEMA)


class JsonDecoderFactory:
    """The `json` message encoding of the MCAP registry (the stock
    packages ship only protobuf/ROS decoders)."""

    def decoder_for(self, message_encoding, schema):
        if message_encoding == "json":
            return lambda data: json.loads(data)
        return None


def rotation(q):
    x, y, z, w = q.x, q.y, q.z, q.w
    return [[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]]


def check(path, scantag, published):
    counts = {}
    transforms = {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory(), JsonDecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None, "no summary: file not finished"
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if schema.name == "foxglove.RawImage":
                assert decoded.encoding == "16UC1", decoded.encoding
                assert len(decoded.data) == decoded.width * decoded.height * 2
                assert decoded.step == decoded.width * 2
            elif schema.name == "foxglove.CameraCalibration":
                assert len(decoded.K) == 9 and decoded.K[8] == 1.0
            elif schema.name == "foxglove.FrameTransform":
                assert decoded.parent_frame_id == "world", decoded.parent_frame_id
                q = decoded.rotation
                assert abs(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w - 1) < 1e-9, q
                transforms[decoded.child_frame_id] = decoded
            elif schema.name == "foxglove.PointCloud":
                assert {f.name for f in decoded.fields} >= {"x", "y", "z"}
            elif channel.message_encoding == "json":
                assert isinstance(decoded, dict) and decoded.get("seq") == message.sequence, decoded
                if channel.topic.endswith("/truth"):
                    TRUTH.validate(decoded)
                    want = TRUTH_SCHEMA
                elif channel.topic == "/tags":
                    TAG.validate(decoded)
                    want = TAG_SCHEMA
                else:
                    want = None
                if published and want is not None:
                    assert schema.encoding == "jsonschema", (channel.topic, schema.encoding)
                    assert json.loads(schema.data) == want, f"{channel.topic}: schema {schema.name} is not the published one"
        meta = [m for m in reader.iter_metadata() if m.name == "scantag.sensor"]
        assert meta, "no scantag.sensor metadata"
    ours = json.loads(subprocess.run([scantag, "inspect", path], check=True, capture_output=True, text=True).stdout)
    # Each /tf transform is its sensor's declared extrinsic (world ← sensor),
    # the rotation rebuilt here from the quaternion.
    for s in ours["sensors"]:
        t = transforms.get(s["id"])
        if t is None:
            assert not published, f"no /tf transform for sensor {s['id']}"
            continue
        e = s["extrinsic"]
        r = rotation(t.rotation)
        for i in range(3):
            for j in range(3):
                assert abs(r[i][j] - e[4 * i + j]) < 1e-6, (s["id"], i, j, r[i][j], e[4 * i + j])
        tr = t.translation
        assert max(abs(tr.x - e[3]), abs(tr.y - e[7]), abs(tr.z - e[11])) < 1e-9, (s["id"], tr)
    for ch in ours["channels"]:
        assert counts.get(ch["topic"]) == ch["count"], (ch["topic"], counts.get(ch["topic"]), ch["count"])
    truth = sum(n for t, n in counts.items() if t.endswith("/truth"))
    tags = counts.get("/tags", 0)
    print(f"{path}: {sum(counts.values())} messages decoded by the mcap reader ({truth} ground truths, {tags} tags valid, "
          f"{len(transforms)} sensor transforms"
          f"{', published schemas' if published else ''}); counts match scantag inspect: ok")


def main():
    args = sys.argv[1:]
    scantag = "target/debug/scantag"
    published = False
    while args and args[0].startswith("--"):
        a = args.pop(0)
        if a.startswith("--bin="):
            scantag = a.split("=", 1)[1]
        elif a == "--published-schemas":
            published = True
        else:
            sys.exit(f"unknown option {a}")
    failures = 0
    for p in args:
        try:
            check(p, scantag, published)
        except Exception as e:  # noqa: BLE001 - report and count every failure
            failures += 1
            print(f"{p}: FAIL {e!r}")
    print(f"mcap readers: {len(args) - failures} passed, {failures} failed")
    sys.exit(1 if failures or not args else 0)


if __name__ == "__main__":
    main()
