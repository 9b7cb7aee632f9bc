"""Bus logs in any format python-can reads or writes, chosen by the file's suffix.

Reading (`can-hil dump`, `can-hil busload`, can.buslog):

  .log            candump -L, through the strict reader can.candump (every defect one
                  InputError naming file and line)
  .asc .blf .csv  python-can's readers (can.LogReader); a defect is one InputError
  .trc .db        naming the file, the format and the record number (1 = the first
  .mf4            message), never a traceback; .mf4 needs asammdf installed.  (A line
                  python-can's ASC reader does not recognise it skips without a word;
                  a binary BLF record's data bytes carry no checksum; a BLF file cut
                  short is caught by the size in its header.)
  X.gz            any of the above compressed with gzip (X.log.gz: the strict reader)

A file with another suffix is read as candump -L text (what `candump -L > file` gives).

Writing (`can-hil run --log-format`): convert() copies a log into another format through
python-can's can.Logger (the format from the destination's suffix).  Vector ASC keeps
the start of the measurement to the millisecond (its header), so absolute timestamps
move by less than 1 ms, the same shift for every frame (intervals and delays are kept to
the microsecond); python-can's TRC writer has no CAN FD, so a log with FD frames (the
SecOC data path) cannot be written as .trc.
"""

from __future__ import annotations

import gzip
import logging
from collections.abc import Iterator
from pathlib import Path

import can

from can_hil.can import candump
from can_hil.errors import InputError

#: `can-hil run --log-format`: name -> suffix of the extra copy of bus.log
WRITE_FORMATS = {"candump": ".log", "asc": ".asc", "blf": ".blf", "trc": ".trc"}
FORMAT_NAMES = {
    ".log": "candump",
    ".asc": "Vector ASC",
    ".blf": "Vector BLF",
    ".csv": "python-can CSV",
    ".trc": "PEAK TRC",
    ".db": "python-can SQLite",
    ".mf4": "ASAM MF4",
}


def _have_asammdf() -> bool:
    import importlib.util

    return importlib.util.find_spec("asammdf") is not None


def read_suffixes() -> list[str]:
    """The suffixes read by python-can's LogReader in the installed version (.mf4 only
    with asammdf installed); .log is read by can.candump."""
    from can.io.player import MESSAGE_READERS

    return [s for s in MESSAGE_READERS if s != ".mf4" or _have_asammdf()]


def log_suffix(path: Path) -> tuple[str, bool]:
    """(format suffix, gzip-compressed) of a log file's name, lower case."""
    sufs = [s.lower() for s in path.suffixes]
    if sufs and sufs[-1] == ".gz":
        return (sufs[-2] if len(sufs) >= 2 else ""), True
    return (sufs[-1] if sufs else ""), False


def read(path: str | Path) -> Iterator[can.Message]:
    """The messages of a bus log in file order, its format from its suffix (module doc);
    InputError (one line) at the first bad record."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"no such log file: {p}")
    suf, gz = log_suffix(p)
    if suf == ".mf4" and not _have_asammdf():
        raise InputError(f"{p}: reading ASAM MF4 logs needs asammdf (pip install asammdf)")
    if suf in read_suffixes() and suf != ".log":
        yield from _read_python_can(p, suf, gz)
    elif gz:
        yield from _read_candump_gz(p)
    else:
        yield from candump.read(p)


def _read_candump_gz(p: Path) -> Iterator[can.Message]:
    try:
        with gzip.open(p, "rb") as f:
            raws = f.read().splitlines(keepends=True)
    except (OSError, EOFError) as exc:
        raise InputError(f"{p}: not a readable gzip file ({exc})") from None
    for lineno, raw in enumerate(raws, 1):
        where = f"{p}:{lineno}: "
        try:
            line = raw.decode("ascii")
        except UnicodeDecodeError:
            raise InputError(f"{where}not ASCII text (a candump log is ASCII)") from None
        msg = candump.parse_line(line, where)
        if msg is not None:
            yield msg


class _Warnings(logging.Handler):
    """python-can's text readers log a warning and skip a line they cannot parse (TRC):
    kept here, so the skip becomes an error."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.seen: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.seen.append(record.getMessage())


def _read_python_can(p: Path, suf: str, gz: bool = False) -> Iterator[can.Message]:
    name = FORMAT_NAMES.get(suf, suf)
    # ASC: absolute timestamps (the measurement's start from the header plus each offset)
    kw = {"relative_timestamp": False} if suf == ".asc" else {}
    log = logging.getLogger("can")
    catch = _Warnings()
    n = 0

    def bad(detail: str) -> InputError:
        what = f"at record {n + 1}" + (" (or in the header before it)" if n == 0 else "")
        return InputError(f"{p}: not a valid {name} log {what}: {detail[:160]}")

    log.addHandler(catch)
    propagate, log.propagate = log.propagate, False
    try:
        with can.LogReader(p, **kw) as reader:
            # python-can's BLF reader stops without a word at a cut container: the
            # header's file size tells (a file cut short in a copy or a killed writer)
            size = int(getattr(reader, "file_size", 0) or 0)
            if suf == ".blf" and not gz and size > p.stat().st_size:
                raise bad(
                    f"truncated: the header gives {size} bytes, the file has {p.stat().st_size}"
                )
            for m in reader:
                if catch.seen:
                    raise bad(catch.seen[0])
                n += 1
                yield m
        if catch.seen:
            raise bad(catch.seen[0])
    except InputError:
        raise
    except Exception as exc:  # python-can's readers raise many kinds on a corrupt file
        raise bad(str(exc).splitlines()[0] if str(exc) else type(exc).__name__) from None
    finally:
        log.removeHandler(catch)
        log.propagate = propagate


def convert(src: str | Path, dst: str | Path) -> int:
    """Copy the log src (any readable format) to dst in the format of dst's suffix
    (python-can's can.Logger); the number of messages written.  InputError (and no
    dst left behind) for a record the format cannot hold."""
    s, d = Path(src), Path(dst)
    suf, _ = log_suffix(d)
    n = 0
    try:
        with can.Logger(d) as w:
            for m in read(s):
                if suf == ".trc" and m.is_fd:
                    raise InputError(
                        f"{d}: python-can's TRC writer has no CAN FD; {s} holds CAN FD "
                        f"frames (record {n + 1}): choose --log-format asc or blf"
                    )
                w.on_message_received(m)
                n += 1
    except BaseException:
        d.unlink(missing_ok=True)
        raise
    return n
