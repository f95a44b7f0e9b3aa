#!/usr/bin/env python3
"""onnxruntime on the committed model's encoder.onnx, one thread, the same
inputs as benches/encoder.rs (batch 1 latency, batch 8 throughput), so
BENCHMARKS.md can quote tract / onnxruntime ratios from one machine.

    python3 benches/compare_onnxruntime.py [models/small-bodies]
"""
import statistics
import sys
import time

import numpy as np
import onnxruntime as ort

model = sys.argv[1] if len(sys.argv) > 1 else "models/small-bodies"
opts = ort.SessionOptions()
opts.intra_op_num_threads = 1
opts.inter_op_num_threads = 1
sess = ort.InferenceSession(f"{model}/encoder.onnx", opts, providers=["CPUExecutionProvider"])
rng = np.random.default_rng(1)
for n in (1024, 2048):
    for b in (1, 8):
        x = (rng.uniform(-1, 1, (b, n, 3)) * [0.3, 0.2, 0.9]).astype(np.float32)
        for _ in range(20):
            sess.run(None, {"points": x})
        t = []
        for _ in range(200 if b == 1 else 50):
            t0 = time.perf_counter()
            sess.run(None, {"points": x})
            t.append(time.perf_counter() - t0)
        med = statistics.median(t)
        print(f"onnxruntime N={n} batch={b}: median {med * 1e3:.3f} ms ({b / med:.0f} clouds/s)")
