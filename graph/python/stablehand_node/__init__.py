"""The stablehand node SDK for Python: a node of a graph, started by `stablehand run`, that reads
clips from its inputs and sends rows to its outputs over the graph's Zenoh edges.

    from stablehand_node import Node

    with Node() as node:
        for clip, batches in node.clips("world"):
            node.send("q", {"clip_id": [...], "frame": [...], ...})
            node.end_clip("q", clip)

Everything of the wire protocol (graph/README.md, "Writing a node in any language") is in here:
the Zenoh session with the graph's endpoints (scouting and Zenoh shared memory off, the graph's
`auth:` if any), liveliness tokens and the wait for every consumer, sequence numbers, Arrow IPC
framing, in-band end of clip / end of stream, and the acknowledgements at the end. The schemas
come from the launcher (the Rust contract, `schemas/`), never from a copy: rows are checked
against them and a bad one is refused naming the output, the field and the row.
"""

import io
import json
import math
import os
import sys
import threading
import time

import pyarrow as pa
import zenoh

__all__ = ["Node", "RowError"]

EXIT_PARTIAL = 3  # done, but some clips were skipped (the launcher's EXIT_PARTIAL)


class RowError(ValueError):
    """Rows that do not fit an output's schema (the message names the output, field and row)."""


def _config(peer):
    c = zenoh.Config()
    settings = [
        ("mode", '"peer"'),
        ("scouting/multicast/enabled", "false"),
        ("scouting/gossip/enabled", "false"),
        ("transport/shared_memory/enabled", "false"),
        ("listen/endpoints", json.dumps(peer["listen"])),
        ("connect/endpoints", json.dumps(peer["connect"])),
        ("connect/timeout_ms", "-1"),
        ("connect/exit_on_failure", "false"),
    ]
    auth = peer.get("auth")
    if auth:
        with open(auth["password_file"]) as f:
            password = f.read().strip()
        usrpwd = {"user": auth["user"], "password": password, "dictionary_file": auth["dictionary_file"]}
        settings.append(("transport/auth/usrpwd", json.dumps(usrpwd)))
    for key, value in settings:
        c.insert_json5(key, value)
    return c


def _schema(hex_ipc):
    """A stream's schema as the launcher sends it: the Rust contract, never a copy."""
    return pa.ipc.open_stream(bytes.fromhex(hex_ipc)).schema


def _check(check, value):
    """Why `value` (a number, a list of numbers or None) fails the contract's check, or None."""
    if check is None or value is None:
        return None
    for x in value if isinstance(value, (list, tuple)) else [value]:
        if not isinstance(x, (int, float)):
            continue
        if check == "finite" and not math.isfinite(x):
            return f"{x} is not finite"
        if check == "unit" and not 0.0 <= x <= 1.0:
            return f"{x} is outside [0, 1]"
        if check == "non_negative" and not (math.isfinite(x) and x >= 0.0):
            return f"{x} is not a finite value >= 0"
    return None


def _ipc(batch):
    sink = io.BytesIO()
    with pa.ipc.new_stream(sink, batch.schema) as w:
        w.write_batch(batch)
    return sink.getvalue()


class _Output:
    def __init__(self, session, wire, control_schema):
        if not wire.get("zenoh"):
            raise RuntimeError(f"output '{wire['name']}' has no remote consumer: give the node its own host")
        self.name, self.key = wire["name"], wire["zenoh"]["key"]
        self.want = wire["zenoh"]["subscribers"]
        self.schema = _schema(wire["arrow_schema_hex"])
        self.checks = wire.get("checks", {})
        self.control_schema = control_schema
        cc = zenoh.CongestionControl.BLOCK if wire["zenoh"]["lossless"] else zenoh.CongestionControl.DROP
        self.publisher = session.declare_publisher(self.key, congestion_control=cc)
        self.acks = session.declare_subscriber(f"{self.key}/ack/*", zenoh.handlers.FifoChannel(64))
        self.session, self.seq, self.connected = session, 0, False

    def connect(self, timeout=60.0):
        deadline = time.time() + timeout
        while not self.connected:
            replies = self.session.liveliness().get(f"{self.key}/sub/*", timeout=2.0)
            seen = sum(1 for r in replies if r.ok is not None)
            if seen >= self.want:
                self.connected = True
            elif time.time() > deadline:
                raise RuntimeError(f"output '{self.name}': {seen} of {self.want} consumer(s) connected after {timeout} s")
            else:
                time.sleep(0.05)

    def put(self, batch):
        self.connect()
        self.publisher.put(_ipc(batch), attachment=self.seq.to_bytes(8, "little"))
        self.seq += 1

    def control(self, kind, clip=None):
        cols = [pa.array([kind]), pa.array([clip], pa.utf8()), pa.array([None], pa.utf8())]
        self.put(pa.record_batch(cols, schema=self.control_schema))

    def batch(self, rows):
        """A RecordBatch of this output's schema from a batch, a dict of columns or a list of dicts."""
        if isinstance(rows, pa.RecordBatch):
            rows = rows.to_pydict()
        if isinstance(rows, list):
            rows = {f.name: [r.get(f.name) for r in rows] for f in self.schema}
        unknown = sorted(set(rows) - set(self.schema.names))
        if unknown:
            raise RowError(f"output '{self.name}': unknown field(s) {unknown} (fields: {self.schema.names})")
        n = {len(v) for v in rows.values()}
        if len(n) > 1:
            raise RowError(f"output '{self.name}': columns of different lengths {sorted(n)}")
        n = n.pop() if n else 0
        cols = []
        for f in self.schema:
            values = rows.get(f.name)
            if values is None:
                if not f.nullable:
                    raise RowError(f"output '{self.name}': field '{f.name}' is missing")
                values = [None] * n
            width = getattr(f.type, "list_size", None)
            for i, v in enumerate(values):
                if v is None and not f.nullable:
                    raise RowError(f"output '{self.name}': field '{f.name}' row {i}: null in a non-null field")
                if width is not None and v is not None:
                    if len(v) != width:
                        raise RowError(f"output '{self.name}': field '{f.name}' row {i}: {len(v)} values, expected {width}")
                    if any(isinstance(x, float) and not math.isfinite(x) for x in v):
                        raise RowError(f"output '{self.name}': field '{f.name}' row {i}: not finite")
                why = _check(self.checks.get(f.name), v)
                if why:
                    raise RowError(f"output '{self.name}': field '{f.name}' row {i}: {why}")
            try:
                cols.append(pa.array(values, f.type))
            except (pa.ArrowException, TypeError, ValueError) as e:
                raise RowError(f"output '{self.name}': field '{f.name}': {e}") from None
        return pa.record_batch(cols, schema=self.schema)


def _heartbeat(node):
    """Touch `<state>/heartbeat/<node>` every second (the launcher's liveness check, as the Rust
    SDK does): a stopped or hung process stops touching it."""
    state = os.environ.get("STABLEHAND_STATE")
    if not state:
        return
    path = os.path.join(state, "heartbeat", node)

    def beat():
        while True:
            try:
                os.makedirs(os.path.dirname(path), exist_ok=True)
                with open(path, "a"):
                    os.utime(path)
            except OSError:
                return  # the state is gone: the run is over
            time.sleep(1.0)

    threading.Thread(target=beat, daemon=True).start()


class Node:
    """This process's node: its wiring from the launcher, its session, inputs and outputs."""

    def __init__(self):
        self.wiring = json.loads(os.environ["STABLEHAND_WIRING"])
        self.id = self.wiring["node"]
        _heartbeat(self.id)
        self.run_id = self.wiring["run_id"]
        if not self.wiring.get("zenoh"):
            raise RuntimeError(f"node '{self.id}': no Zenoh edges (a Python node sits on a host of its own)")
        self.session = zenoh.open(_config(self.wiring["zenoh"]))
        control = _schema(self.wiring["control_schema_hex"])
        self._outputs = {w["name"]: _Output(self.session, w, control) for w in self.wiring["outputs"]}
        self._inputs, self._skipped = {}, []
        for w in self.wiring["inputs"]:
            key = w["link"]["Zenoh"]["key"]
            sub = self.session.declare_subscriber(key, zenoh.handlers.FifoChannel(max(2, 2 * w.get("queue", 4))))
            token = self.session.liveliness().declare_token(f"{key}/sub/{self.id}")
            self._inputs[w["name"]] = (w, key, sub, token)

    def log(self, *parts):
        print(f"{self.id}:", *parts, file=sys.stderr, flush=True)

    def clips(self, name):
        """Yield (clip_id, [RecordBatch]) for each clip of input `name`, in order, to the end of
        its stream (then acknowledge the end to the producer)."""
        if name not in self._inputs:
            raise KeyError(f"node '{self.id}' has no input '{name}' (inputs: {sorted(self._inputs)})")
        wire, key, sub, _ = self._inputs[name]
        batches = []
        while True:
            sample = sub.recv()
            for batch in pa.ipc.open_stream(sample.payload.to_bytes()):
                stream = (batch.schema.metadata or {}).get(b"stablehand.stream", b"").decode()
                if stream == "control":
                    for kind, clip in zip(batch.column("kind").to_pylist(), batch.column("clip_id").to_pylist()):
                        if kind == "end_of_clip":
                            yield clip, batches
                            batches = []
                        elif kind == "end_of_stream":
                            self.session.put(f"{key}/ack/{self.id}", b"", congestion_control=zenoh.CongestionControl.BLOCK)
                            return
                elif stream != wire["schema"]:
                    raise RuntimeError(f"input '{name}': expected {wire['schema']}, got {stream!r}")
                else:
                    batches.append(batch)

    def send(self, name, rows):
        """Send rows (a RecordBatch, a dict of columns, or a list of dicts) on output `name`."""
        if name not in self._outputs:
            raise KeyError(f"node '{self.id}' has no output '{name}' (outputs: {sorted(self._outputs)})")
        out = self._outputs[name]
        out.put(out.batch(rows))

    def skip(self, clip, why):
        """Report `clip` as bad input and skipped: the node goes on with the others and, at the
        end, exits 3 (done, some clips skipped), so the run finishes and then fails naming it."""
        self.log(f"skipping: clip {clip}: {why}")
        self._skipped.append(clip)

    def end_clip(self, name, clip):
        """Every row of `clip` has been sent on output `name`."""
        self._outputs[name].control("end_of_clip", clip)

    def close(self, timeout=600.0):
        """End every output's stream and wait until each consumer has received everything."""
        for out in self._outputs.values():
            out.control("end_of_stream")
        for out in self._outputs.values():
            acked, deadline = set(), time.time() + timeout
            while len(acked) < out.want and time.time() < deadline:
                s = out.acks.recv()
                acked.add(str(s.key_expr))
            if len(acked) < out.want:
                self.log(f"output '{out.name}': {len(acked)} of {out.want} consumer(s) acknowledged the end")
        self.session.close()

    def __enter__(self):
        return self

    def __exit__(self, kind, value, tb):
        if kind is None:
            self.close()
            if self._skipped:
                raise SystemExit(EXIT_PARTIAL)
        else:
            self.session.close()
        return False
