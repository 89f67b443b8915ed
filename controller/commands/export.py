"""`platformd export LOG --csv|--parquet|--mcap|--mat OUT`: a run log (or CSV) in the formats the field's tools open."""
from __future__ import annotations

import sys

from controller.commands.common import check_output_file
from controller.outputs import write_atomic
from rig.errors import UserError

# option -> (help, suffixes it takes or None for any): checked and written in this order
FORMATS = {
    "csv": ("write the CSV interchange format (t, ref_i, pos_i, u_i, state, fault_flags, segment; a '# units:' line)",
            None),
    "parquet": ("write every column and the metadata as Parquet (unit and value table in each field's metadata)",
                None),
    "mcap": ("write MCAP for Foxglove: /strokes, /commands, /pose, /state, /faults, /log (JSON, jsonschema)",
             {"mcap"}),
    "mat": ("write a MATLAB .mat file: a struct per group, SI units in the names, units, enums and meta structs",
            {"mat"}),
}


def add_arguments(parser) -> None:
    parser.add_argument("log", metavar="LOG", help="run log file, directory (its newest log) or CSV")
    for option, (text, _) in FORMATS.items():
        parser.add_argument(f"--{option}", metavar="OUT", help=text)
    parser.add_argument("--force", action="store_true", help="overwrite existing output files (never the input)")


def run(args) -> int:
    from runlog import csvlog, export_mat, export_mcap, export_parquet
    from runlog.reader import read_log

    # looked up when called, so a test can replace a writer (a full disk half-way through)
    writers = {"csv": lambda log, tmp: csvlog.write_csv(log, tmp),
               "parquet": lambda log, tmp: export_parquet.write_parquet(log, tmp),
               "mcap": lambda log, tmp: export_mcap.write_mcap(log, tmp),
               "mat": lambda log, tmp: export_mat.write_mat(log, tmp)}

    wanted = [option for option in FORMATS if getattr(args, option)]
    if not wanted:
        raise UserError("export: say what to write: one or more of " + ", ".join(f"--{o} OUT" for o in FORMATS))
    log = read_log(args.log)
    taken = [args.log, log.path]
    for option in wanted:  # every output checked before any is written
        check_output_file(getattr(args, option), f"--{option}", inputs=taken, force=args.force, suffixes=FORMATS[option][1])
        taken.append(getattr(args, option))
    if log.truncated:
        print(f"export: {log.path} was cut short (run killed); exporting its {log.n_ticks} complete ticks", file=sys.stderr)
    for option in wanted:
        write_atomic(getattr(args, option), lambda tmp, write=writers[option]: write(log, tmp))
        print(f"{option}: {getattr(args, option)}")
    return 0

