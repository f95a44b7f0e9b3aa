#!/usr/bin/env python3
"""Every response the daemon gives matches docs/daemon-openapi.yaml (#14),
checked by an independent validator (openapi-core), so the document cannot
drift from the router. Starts `scantag serve` on a loopback port, sends the
good requests of every route and the refusals (400, 401, 404, 408, 409, 413,
422), and validates each response against its operation; responses to
requests the document has no operation for (unknown routes, wrong methods)
must still be the document's Error object.

    python3 tests/daemon/openapi_check.py [--bin target/debug/scantag]
"""
import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request

try:
    from openapi_core import OpenAPI
    from openapi_core.testing import MockRequest, MockResponse
    import jsonschema
    import yaml
except ImportError as e:
    print(f"FAIL: pip install openapi-core ({e})", file=sys.stderr)
    sys.exit(1)

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
SPEC = os.path.join(ROOT, "docs", "daemon-openapi.yaml")
TOKEN = "openapi-check"


def http(base, method, path, body=None, ctype=None, token=None):
    req = urllib.request.Request(base + path, data=body, method=method)
    if ctype:
        req.add_header("Content-Type", ctype)
    if token:
        req.add_header("Authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return r.status, r.headers.get("Content-Type", ""), r.read()
    except urllib.error.HTTPError as e:
        return e.code, e.headers.get("Content-Type", ""), e.read()


def ply(points):
    head = ("ply\nformat ascii 1.0\nelement vertex %d\nproperty float x\n"
            "property float y\nproperty float z\nend_header\n" % len(points))
    return (head + "".join("%g %g %g\n" % tuple(p) for p in points)).encode()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bin", default="target/debug/scantag")
    args = ap.parse_args()
    spec = OpenAPI.from_file_path(SPEC)
    with open(SPEC) as f:
        error_schema = yaml.safe_load(f)["components"]["schemas"]["Error"]
    model = os.path.join(ROOT, "models", "untrained-small")
    arch = json.load(open(os.path.join(model, "model.json")))["arch"]
    with tempfile.TemporaryDirectory() as tmp:
        proc = subprocess.Popen(
            [args.bin, "serve", "--model", model, "--gallery", os.path.join(tmp, "g.gallery"),
             "--listen", "127.0.0.1:0", "--token", TOKEN, "--max-body", "65536",
             "--request-timeout-ms", "1000"],
            stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        try:
            line = proc.stdout.readline().strip()
            assert line.startswith("LISTEN "), line
            addr = line.split()[1]
            base = "http://" + addr
            return run_checks(spec, error_schema, base, addr, arch)
        finally:
            proc.terminate()
            proc.wait(timeout=30)


def run_checks(spec, error_schema, base, addr, arch):
    n = lambda k: [0.1 * (i % 7) for i in range(arch[k])]
    codes = {"r": [1, 0, 0, 0], "x": n("latent"), "z_r": n("z_r"), "z_e": n("z_e"),
             "z_i": n("z_i"), "logvar_r": [], "logvar_e": [], "logvar_i": []}
    pts = [[0.01 * i, 0.02 * (i % 5), -0.01 * (i % 3)] for i in range(64)]
    J = "application/json"
    cases = [
        # (what, method, path, body, content type, token, expected status)
        ("health", "GET", "/v1/health", None, None, None, 200),
        ("metrics", "GET", "/metrics", None, None, None, 200),
        ("add by codes", "POST", "/v1/entries", {"id": "a", "label": "p", "codes": codes}, J, TOKEN, 201),
        ("add by points", "POST", "/v1/entries", {"id": "b", "label": "q", "points": pts, "metadata": {"k": [1, 2]}}, J, TOKEN, 201),
        ("get", "GET", "/v1/entries/a", None, None, None, 200),
        ("query codes", "POST", "/v1/query", {"codes": codes, "k": 2}, J, None, 200),
        ("query vector", "POST", "/v1/query", {"vector": n("z_i"), "space": "shape"}, J, None, 200),
        ("query points", "POST", "/v1/query", {"points": pts}, J, None, 200),
        ("query PLY", "POST", "/v1/query?space=pose&k=1", ply(pts), "application/x-ply", None, 200),
        ("malformed JSON", "POST", "/v1/query", b"{", J, None, 400),
        ("unknown field", "POST", "/v1/query", {"codes": codes, "nope": 1}, J, None, 400),
        ("crafted PLY", "POST", "/v1/query", b"ply\nformat binary_little_endian 1.0\nelement vertex 2147483648\nend_header\n", "application/x-ply", None, 400),
        ("bad query string", "POST", "/v1/query?k=many", ply(pts), "application/x-ply", None, 400),
        ("no token", "POST", "/v1/entries", {"label": "p", "codes": codes}, J, None, 401),
        ("wrong token", "DELETE", "/v1/entries/a", None, None, "nope", 401),
        ("duplicate", "POST", "/v1/entries", {"id": "a", "label": "p", "codes": codes}, J, TOKEN, 409),
        ("too large", "POST", "/v1/query", b" " * 70000, J, None, 413),
        ("wrong width", "POST", "/v1/query", {"vector": [1.0], "space": "shape"}, J, None, 422),
        ("k = 0", "POST", "/v1/query", {"codes": codes, "k": 0}, J, None, 422),
        ("deep metadata", "POST", "/v1/entries", {"label": "p", "codes": codes, "metadata": json.loads("[" * 40 + "]" * 40)}, J, TOKEN, 422),
        ("wide logvar", "POST", "/v1/entries", {"label": "p", "codes": dict(codes, logvar_i=[0.0] * 50)}, J, TOKEN, 422),
        ("missing entry", "GET", "/v1/entries/zz", None, None, None, 404),
        ("delete", "DELETE", "/v1/entries/b", None, None, TOKEN, 200),
        ("delete missing", "DELETE", "/v1/entries/b", None, None, TOKEN, 404),
    ]
    failures = 0
    for what, method, path, body, ctype, token, want in cases:
        raw = json.dumps(body).encode() if isinstance(body, (dict, list)) else body
        status, rtype, data = http(base, method, path, raw, ctype, token)
        problem = None
        if status != want:
            problem = f"status {status}, expected {want}: {data[:200]!r}"
        else:
            p, _, q = path.partition("?")
            args = dict(kv.split("=", 1) for kv in q.split("&")) if q else {}
            # The document's server URL: the port here is a free one.
            req = MockRequest("http://127.0.0.1:7878", method.lower(), p, args=args, data=raw,
                              content_type=ctype or "application/json",
                              headers={"Authorization": f"Bearer {token}"} if token else None)
            resp = MockResponse(data, status_code=status, content_type=rtype.split(";")[0])
            try:
                spec.validate_response(req, resp)
            except Exception as e:  # openapi-core raises its own error types
                cause = getattr(e, "__cause__", None)
                detail = "; ".join(str(x.message) for x in getattr(cause, "schema_errors", []) or []) or repr(cause)
                problem = f"response does not match the document: {e!r} ({detail})"
        print(f"{'ok  ' if problem is None else 'FAIL'} {what}: {method} {path} -> {status}")
        if problem:
            print("     " + problem)
            failures += 1
    # Outside the document's operations: still its Error object.
    for what, method, path, want in [("unknown route", "GET", "/v2/x", 404), ("wrong method", "DELETE", "/v1/health", 405)]:
        status, rtype, data = http(base, method, path)
        try:
            assert status == want, f"status {status}, expected {want}"
            assert rtype.startswith("application/json"), rtype
            jsonschema.validate(json.loads(data), error_schema)
            print(f"ok   {what}: {method} {path} -> {status}")
        except Exception as e:
            print(f"FAIL {what}: {e}")
            failures += 1
    # A request whose body never completes: 408 with the Error object.
    s = socket.create_connection(addr.rsplit(":", 1) and (addr.rsplit(":", 1)[0], int(addr.rsplit(":", 1)[1])))
    s.sendall(b"POST /v1/query HTTP/1.1\r\nHost: x\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n{")
    s.settimeout(10)
    reply = s.recv(4096).decode(errors="replace")
    s.close()
    head, _, body = reply.partition("\r\n\r\n")
    ok408 = head.startswith("HTTP/1.1 408")
    try:
        jsonschema.validate(json.loads(body[body.find("{"):body.rfind("}") + 1]), error_schema)
    except Exception:
        ok408 = False
    print(f"{'ok  ' if ok408 else 'FAIL'} slow body: 408 with an Error object")
    failures += 0 if ok408 else 1
    total = len(cases) + 3
    print(f"openapi: {total - failures}/{total} responses match docs/daemon-openapi.yaml")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
