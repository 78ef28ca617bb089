"""Read a stablehand motion dataset directory with real pyarrow and print a JSON summary.

usage: read_dataset.py DIR
"""

import json
import sys

import pyarrow.parquet as pq


def main():
    table = pq.read_table(sys.argv[1])
    meta = {k.decode(): v.decode() for k, v in (table.schema.metadata or {}).items()}
    wrist = table.column("wrist_m").to_pylist()
    print(json.dumps({
        "rows": table.num_rows,
        "clips": sorted(set(table.column("clip_id").to_pylist())),
        "hands": sorted(set(table.column("hand").to_pylist())),
        "stream": meta.get("stablehand.stream"),
        "version": meta.get("stablehand.version"),
        "theta_width": len(table.column("theta")[0].as_py()),
        "first_wrist": wrist[0],
    }))


if __name__ == "__main__":
    main()
