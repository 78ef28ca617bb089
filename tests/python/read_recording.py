"""Read an MCAP recording with the `mcap` package and pyarrow, independently of stablehand:
print, per channel, its encodings, schema name, message count and (Arrow channels) row count,
and (JSON channels) the pose count of the first message (JSON on stdout).

usage: read_recording.py FILE.mcap
"""

import json
import sys

import pyarrow as pa
from mcap.reader import make_reader


def main():
    out = {}
    with open(sys.argv[1], "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            c = out.setdefault(
                channel.topic,
                {
                    "message_encoding": channel.message_encoding,
                    "schema": schema.name,
                    "schema_encoding": schema.encoding,
                    "messages": 0,
                    "rows": 0,
                },
            )
            c["messages"] += 1
            if channel.message_encoding == "arrow":
                # The schema record's IPC Schema message followed by one RecordBatch message.
                table = pa.ipc.open_stream(schema.data + message.data).read_all()
                c["rows"] += table.num_rows
                c["stream"] = table.schema.metadata[b"stablehand.stream"].decode()
            elif "first_poses" not in c:
                poses = json.loads(message.data)["poses"]
                c["first_poses"] = len(poses)
                c["first_position"] = poses[0]["position"]
    json.dump(out, sys.stdout)


main()
