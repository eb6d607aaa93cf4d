"""pyarrow side of the storage benchmark: the same rows (read, untimed, from the parts fame wrote), written
with the same settings (zstd level 1, the same row-group size, one file) and read back on one thread, as
fame does; prints JSON."""
import json
import sys
import tempfile
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

parts = sorted(Path(sys.argv[1]).glob("part-*.parquet"))
table = pa.concat_tables([pq.read_table(p) for p in parts])
row_group = pq.ParquetFile(parts[0]).metadata.row_group(0).num_rows
with tempfile.TemporaryDirectory() as d:
    path = Path(d) / "steps.parquet"
    t = time.perf_counter()
    pq.write_table(table, path, compression="zstd", compression_level=1, row_group_size=row_group)
    write = time.perf_counter() - t
    t = time.perf_counter()
    back = pq.read_table(path, use_threads=False)
    read = time.perf_counter() - t
    assert back.num_rows == table.num_rows
    print(json.dumps({
        "write_steps_per_s": table.num_rows / write,
        "read_steps_per_s": table.num_rows / read,
        "bytes_per_step": path.stat().st_size / table.num_rows,
        "pyarrow": pa.__version__,
    }))
