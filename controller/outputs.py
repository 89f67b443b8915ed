"""Outputs written whole or not at all: a file through a temporary beside it, a set of files through a staging directory."""
from __future__ import annotations

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path


def readable_mode() -> int:
    """The mode a plain new file gets under the current umask (mkstemp makes temporaries 0600)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def write_atomic(path, write) -> Path:
    """write(tmp_path) into a temporary file beside path, then rename it into place: a failure leaves no file.

    The temporary name keeps path's suffix, so writers that pick the format from the name (savefig) still can.
    """
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.absolute().parent, prefix=f".{path.name}.", suffix=f".partial{path.suffix}")
    os.close(fd)
    try:
        write(Path(tmp))
        os.chmod(tmp, readable_mode())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_text_atomic(path, text: str) -> Path:
    return write_atomic(path, lambda tmp: tmp.write_text(text, encoding="utf-8"))


@contextmanager
def staged_directory(out, main_file: str):
    """Yield an empty staging directory beside out; when the block succeeds its files move into out together.

    main_file (the result others read, e.g. identification.json) is removed from out first and moved in last,
    so whenever it is present the files beside it come from the same run. On any failure or interrupt the
    staging directory is removed and out is left as it was.
    """
    out = Path(out)
    out.absolute().parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(dir=out.absolute().parent, prefix=f".{out.name}.partial-"))
    try:
        yield stage
        out.mkdir(exist_ok=True)
        (out / main_file).unlink(missing_ok=True)
        mode = readable_mode()
        for entry in sorted(stage.iterdir(), key=lambda p: p.name == main_file):
            target = out / entry.name
            if target.is_dir() and not target.is_symlink():
                shutil.rmtree(target)
            if entry.is_file():
                os.chmod(entry, mode)
            os.replace(entry, target)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
