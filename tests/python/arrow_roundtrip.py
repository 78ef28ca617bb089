"""Interop check of the wire format with real pyarrow: read a stablehand IPC stream, check its
schema metadata and values, and write a new stream (same schema, halved quality) back.

usage: arrow_roundtrip.py IN.arrows OUT.arrows
"""

import sys

import pyarrow as pa


def main():
    src, dst = sys.argv[1], sys.argv[2]
    with pa.OSFile(src, "rb") as f:
        reader = pa.ipc.open_stream(f)
        schema = reader.schema
        table = reader.read_all()
    meta = {k.decode(): v.decode() for k, v in (schema.metadata or {}).items()}
    assert meta["stablehand.stream"] == "quality", meta
    assert meta["stablehand.version"] == "1", meta
    assert table.num_rows == 3, table.num_rows
    q = table.column("quality").to_pylist()
    assert all(len(row) == 4 for row in q)
    halved = pa.array([[v / 2 for v in row] for row in q], type=schema.field("quality").type)
    out = table.set_column(schema.get_field_index("quality"), schema.field("quality"), halved)
    out = out.replace_schema_metadata(schema.metadata)
    with pa.OSFile(dst, "wb") as f:
        with pa.ipc.new_stream(f, out.schema) as w:
            w.write_table(out)
    print(table.column("clip_id")[0].as_py())


if __name__ == "__main__":
    main()
