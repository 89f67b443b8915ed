"""`platformd export LOG --csv OUT`: a run log (or CSV) to the CSV interchange format, or to Parquet."""
from __future__ import annotations

import sys

from controller.commands.common import check_output_file
from controller.outputs import write_atomic
from rig.errors import UserError


def add_arguments(parser) -> None:
    parser.add_argument("log", metavar="LOG", help="run log file, directory (its newest log) or CSV")
    parser.add_argument("--csv", metavar="OUT", help="write the CSV interchange format (t, ref_i, pos_i, u_i)")
    parser.add_argument("--parquet", metavar="OUT", help="write every column and the metadata as Parquet")
    parser.add_argument("--force", action="store_true", help="overwrite existing output files (never the input)")


def run(args) -> int:
    from runlog.csvlog import write_csv
    from runlog.reader import read_log

    if not args.csv and not args.parquet:
        raise UserError("export: say what to write: --csv OUT and/or --parquet OUT")
    log = read_log(args.log)
    inputs = [args.log, log.path]
    if args.csv:
        check_output_file(args.csv, "--csv", inputs=inputs, force=args.force)
    if args.parquet:
        check_output_file(args.parquet, "--parquet", inputs=inputs + [args.csv], force=args.force)
    if log.truncated:
        print(f"export: {log.path} was cut short (run killed); exporting its {log.n_ticks} complete ticks", file=sys.stderr)
    if args.csv:
        write_atomic(args.csv, lambda tmp: write_csv(log, tmp))
        print(f"csv: {args.csv}")
    if args.parquet:
        write_atomic(args.parquet, lambda tmp: write_parquet(log, tmp))
        print(f"parquet: {args.parquet}")
    return 0


def write_parquet(log, out_path):
    import pyarrow as pa
    import pyarrow.parquet as pq

    from runlog.metadata import to_json
    from runlog.reader import LogError

    table = pa.table(log.data).replace_schema_metadata({b"platformd": to_json(log.metadata).encode()})
    try:
        pq.write_table(table, str(out_path))
    except OSError as exc:
        raise LogError(out_path, f"cannot write it ({exc})") from None
    return out_path
