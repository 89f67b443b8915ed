"""`platformd export LOG --csv OUT`: a run log (or CSV) to the CSV interchange format, or to Parquet."""
from __future__ import annotations

import sys

from rig.errors import UserError


def add_arguments(parser) -> None:
    parser.add_argument("log", metavar="LOG", help="run log file, directory (its newest log) or CSV")
    parser.add_argument("--csv", metavar="OUT", help="write the CSV interchange format (t, ref_i, pos_i, u_i)")
    parser.add_argument("--parquet", metavar="OUT", help="write every column and the metadata as Parquet")


def run(args) -> int:
    from runlog.csvlog import write_csv
    from runlog.reader import read_log

    if not args.csv and not args.parquet:
        raise UserError("export: say what to write: --csv OUT and/or --parquet OUT")
    log = read_log(args.log)
    if log.truncated:
        print(f"export: {log.path} was cut short (run killed); exporting its {log.n_ticks} complete ticks", file=sys.stderr)
    if args.csv:
        print(f"csv: {write_csv(log, args.csv)}")
    if args.parquet:
        print(f"parquet: {write_parquet(log, args.parquet)}")
    return 0


def write_parquet(log, out_path: str):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from runlog.metadata import to_json
    from runlog.reader import LogError

    table = pa.table(log.data).replace_schema_metadata({b"platformd": to_json(log.metadata).encode()})
    try:
        pq.write_table(table, out_path)
    except OSError as exc:
        raise LogError(out_path, f"cannot write it ({exc})") from None
    return out_path
