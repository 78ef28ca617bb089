#!/usr/bin/env python3
"""An external node in Python: proof that any language can join a stablehand graph.

It subscribes to the `world_observations` stream and publishes a `quality` stream — here a
trivial estimator (q = the detection flag, ê = 0), standing in for your own quality model or
upstream hand estimator. Only `eclipse-zenoh` and `pyarrow` (PyPI) are needed.

The contract (graph/README.md, "Writing a node in any language"):
- The launcher passes the node's wiring as JSON in STABLEHAND_WIRING: its Zenoh endpoints
  (`zenoh.listen`, `zenoh.connect`), and per input/output the key expression.
- Every message is one Arrow IPC *stream* (schema message, record batches, end-of-stream marker),
  its attachment the sender's sequence number as u64 little-endian.
- End of clip / end of stream are messages of the `control` schema on the same key.
- A subscriber declares the liveliness token `<key>/sub/<node id>`; a publisher waits until it
  sees one token per consumer before its first message.
- A subscriber that has received the end of the stream puts an empty acknowledgement on
  `<key>/ack/<node id>`; a publisher waits for one per consumer before it closes its session.
"""

import io
import json
import os
import sys
import time

import pyarrow as pa
import zenoh

wiring = json.loads(os.environ["STABLEHAND_WIRING"])
node = wiring["node"]


def log(*a):
    print(f"{node}:", *a, file=sys.stderr, flush=True)


def config(peer):
    c = zenoh.Config()
    for key, value in [
        ("mode", '"peer"'),
        ("scouting/multicast/enabled", "false"),
        ("scouting/gossip/enabled", "false"),
        ("transport/shared_memory/enabled", "false"),
        ("listen/endpoints", json.dumps(peer["listen"])),
        ("connect/endpoints", json.dumps(peer["connect"])),
        ("connect/timeout_ms", "-1"),
        ("connect/exit_on_failure", "false"),
    ]:
        c.insert_json5(key, value)
    return c


def schema(stream):
    """The quality schema, as stablehand-schemas defines it (schemas/README.md)."""
    q4 = pa.list_(pa.field("item", pa.float32(), nullable=False), 4)
    return pa.schema(
        [
            pa.field("clip_id", pa.utf8(), nullable=False),
            pa.field("frame", pa.uint32(), nullable=False),
            pa.field("error_mm", q4, nullable=False),
            pa.field("quality", q4, nullable=False),
        ],
        metadata={
            "stablehand.stream": stream,
            "stablehand.version": "1",
            "stablehand.units": "error mm; quality in [0,1]",
            "stablehand.frame": "order [left wrist, left fingers, right wrist, right fingers]",
        },
    )


def control(kind, clip=None):
    s = pa.schema(
        [
            pa.field("kind", pa.utf8(), nullable=False),
            pa.field("clip_id", pa.utf8()),
            pa.field("detail", pa.utf8()),
        ],
        metadata={
            "stablehand.stream": "control",
            "stablehand.version": "1",
            "stablehand.units": "",
            "stablehand.frame": "",
        },
    )
    return pa.record_batch([pa.array([kind]), pa.array([clip]), pa.array([None], pa.utf8())], schema=s)


def ipc(batch):
    sink = io.BytesIO()
    with pa.ipc.new_stream(sink, batch.schema) as w:
        w.write_batch(batch)
    return sink.getvalue()


session = zenoh.open(config(wiring["zenoh"]))
(inp,) = [i for i in wiring["inputs"] if i["name"] == "world"]
(out,) = [o for o in wiring["outputs"] if o["name"] == "q"]
in_key, out_key = inp["link"]["Zenoh"]["key"], out["zenoh"]["key"]
subscriber = session.declare_subscriber(in_key, zenoh.handlers.FifoChannel(16))
token = session.liveliness().declare_token(f"{in_key}/sub/{node}")
publisher = session.declare_publisher(out_key, congestion_control=zenoh.CongestionControl.BLOCK)
acks = session.declare_subscriber(f"{out_key}/ack/*", zenoh.handlers.FifoChannel(64))

# Wait for our consumers before the first message (nothing is lost to a late subscriber).
want = out["zenoh"]["subscribers"]
deadline = time.time() + 60
while True:
    seen = sum(1 for r in session.liveliness().get(f"{out_key}/sub/*", timeout=2.0) if r.ok is not None)
    if seen >= want:
        break
    if time.time() > deadline:
        sys.exit(f"{node}: {seen} of {want} consumer(s) of {out_key} connected")
    time.sleep(0.05)

seq = 0


def send(batch):
    global seq
    publisher.put(ipc(batch), attachment=seq.to_bytes(8, "little"))
    seq += 1


frames = 0
while True:
    sample = subscriber.recv()
    reader = pa.ipc.open_stream(sample.payload.to_bytes())
    done = False
    for batch in reader:
        meta = batch.schema.metadata or {}
        stream = meta.get(b"stablehand.stream", b"").decode()
        if stream == "control":
            for kind, clip in zip(batch.column("kind").to_pylist(), batch.column("clip_id").to_pylist()):
                if kind == "end_of_clip":
                    send(control("end_of_clip", clip))
                elif kind == "end_of_stream":
                    done = True
                    # Acknowledge: our producer may now finish.
                    session.put(f"{in_key}/ack/{node}", b"", congestion_control=zenoh.CongestionControl.BLOCK)
            continue
        if stream != "world_observations":
            sys.exit(f"{node}: input world: expected world_observations, got {stream!r}")
        det = [batch.column("left_detected").to_pylist(), batch.column("right_detected").to_pylist()]
        q = [[float(l), float(l), float(r), float(r)] for l, r in zip(*det)]
        q4 = pa.list_(pa.field("item", pa.float32(), nullable=False), 4)
        out_batch = pa.record_batch(
            [
                batch.column("clip_id"),
                batch.column("frame"),
                pa.array([[0.0] * 4] * batch.num_rows, q4),
                pa.array(q, q4),
            ],
            schema=schema("quality"),
        )
        send(out_batch)
        frames += batch.num_rows
    if done:
        break

send(control("end_of_stream"))
# Wait until every consumer has received everything before the session closes.
acked, deadline = set(), time.time() + 600
while len(acked) < want and time.time() < deadline:
    s = acks.recv()
    acked.add(str(s.key_expr))
log(f"published quality for {frames} frame(s); {len(acked)} of {want} consumer(s) acknowledged the end")
del token
session.close()
