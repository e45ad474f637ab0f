"""timeseries.csv's rows formatted in a process of their own: the manager hands over values.

At a hundred UAVs a tick's rows are about a tenth of the manager's cycle
(:func:`~mavform.outputs.files.format_row`, about 9 us a row), and the manager
is the longer side of a lockstep tick while the vehicle host's core has time
to spare. So from :data:`ROWS_PROCESS_MIN_VEHICLES` vehicles the manager sends
each tick's rows as values (one ``marshal`` dump, one write to a pipe) to this
process, which formats them with the same :func:`format_row` and appends them
to the file in one write of whole lines per tick: the same bytes
(docs/scale-history.md, "The rows in a process of their own").

The protocol on the child's stdin: frames of a 5-byte header (one kind byte,
``M`` for marshal or ``P`` for pickle, then a 4-byte little-endian length) and
the dump of a list of rows, each a list of values in the columns' order.
Values that marshal cannot carry (a numpy scalar from a user's law) go by
pickle, so a row's types, and so its text, are the manager's. End of input
ends it: exit 0 after the last write, so a manager killed with ``kill -9``
loses only the rows it had not sent. A frame that cannot be read: one line on
stderr, exit 2, the rows before it on disk.
"""

from __future__ import annotations

import contextlib
import fcntl
import marshal
import os
import pickle
import subprocess
import sys
from collections.abc import Sequence
from itertools import chain
from pathlib import Path
from typing import IO, BinaryIO

from mavform.outputs.files import (
    PROTECTED_COLUMNS,
    TIMESERIES_COLUMNS,
    OutputError,
    format_row,
    write_whole,
)

ROWS_PROCESS_MIN_VEHICLES = 100
"""From this many vehicles a run's rows are formatted by a :class:`RowsProcess`. Measured
pipelined (docs/scale-history.md): the flight loop 0.97x at 101 UAVs and 0.96x at 250, but 1.04x at
31, where handing the rows over costs about what formatting them does."""


def wants_rows_process(choice: bool | None, n_vehicles: int) -> bool:
    """Whether a run's rows go to a :class:`RowsProcess`: ``choice`` (``--rows-process``),
    or None: from :data:`ROWS_PROCESS_MIN_VEHICLES` vehicles."""
    return choice if choice is not None else n_vehicles >= ROWS_PROCESS_MIN_VEHICLES


CLOSE_DEADLINE_S = 120.0
"""How long :meth:`RowsProcess.close` waits for the child to write the rows it was sent."""

PIPE_BYTES = 1 << 20
"""The pipe's capacity asked for (Linux ``F_SETPIPE_SZ``; the default 64 KiB holds one tick
of 250 UAVs' rows): a tick's send must not wait for the child to read."""

_HEADER_BYTES = 5
_KINDS = {"contract": TIMESERIES_COLUMNS, "protected": PROTECTED_COLUMNS}


def _kind_of(columns: Sequence[str]) -> str:
    for kind, cols in _KINDS.items():
        if tuple(columns) == cols:
            return kind
    raise OutputError("columns: must be TIMESERIES_COLUMNS or PROTECTED_COLUMNS")


_MARSHALLED = frozenset({float, int, str, bool, type(None)})
"""The value types marshal gives back as themselves (it would turn a numpy scalar, which has
the buffer protocol, into bytes)."""


def encode_rows(rows: Sequence[Sequence[object]]) -> bytes:
    """One frame of the protocol: ``rows`` by marshal, or by pickle when a value's type is
    not one marshal gives back as itself (a numpy scalar from a user's law)."""
    if set(map(type, chain.from_iterable(rows))) <= _MARSHALLED:
        kind, blob = b"M", marshal.dumps(rows)  # type: ignore[arg-type]
    else:
        kind, blob = b"P", pickle.dumps(rows, protocol=pickle.HIGHEST_PROTOCOL)
    return kind + len(blob).to_bytes(4, "little") + blob


def _read_exactly(stream: BinaryIO, n: int) -> bytes | None:
    """``n`` bytes of ``stream``; None at end of input before the first, ValueError if cut."""
    chunks: list[bytes] = []
    got = 0
    for _ in range(n + 1):
        if got == n:
            return b"".join(chunks)
        chunk = stream.read(n - got)
        if not chunk:
            if got == 0:
                return None
            raise ValueError(f"input ended {n - got} bytes into a frame")
        chunks.append(chunk)
        got += len(chunk)
    raise ValueError("frame read did not complete")  # pragma: no cover - read returns >= 1


def serve(stream: BinaryIO, out: IO[bytes], columns: Sequence[str]) -> int:
    """Format every frame of ``stream`` into ``out`` until end of input; rows written."""
    rows_written = 0
    for _ in range(1 << 40):
        header = _read_exactly(stream, _HEADER_BYTES)
        if header is None:
            return rows_written
        kind, size = header[:1], int.from_bytes(header[1:], "little")
        blob = _read_exactly(stream, size)
        if blob is None:
            raise ValueError("input ended after a frame header")
        if kind == b"M":
            rows = marshal.loads(blob)
        elif kind == b"P":
            rows = pickle.loads(blob)  # the manager's own pipe
        else:
            raise ValueError(f"unknown frame kind {kind!r}")
        text = "".join([format_row(values, columns) for values in rows])
        write_whole(out, text.encode("ascii"))
        rows_written += len(rows)
    return rows_written


def main(argv: Sequence[str] | None = None) -> int:
    """``PATH KIND``: append the rows read from stdin to PATH (KIND: contract or protected)."""
    args = list(sys.argv[1:] if argv is None else argv)
    if len(args) != 2 or args[1] not in _KINDS:
        print("usage: rows_process PATH contract|protected", file=sys.stderr)
        return 2
    try:
        with Path(args[0]).open("ab", buffering=0) as out:
            serve(sys.stdin.buffer, out, _KINDS[args[1]])
    except (OSError, ValueError, EOFError, TypeError, OutputError, pickle.UnpicklingError) as exc:
        print(f"mavform rows process: {args[0]}: {exc}", file=sys.stderr)
        return 2
    return 0


class RowsProcess:
    """The manager's end: a child that formats and appends the rows of ``path``.

    The file must already hold its header. :meth:`send` hands over one tick's
    rows; :meth:`close` ends the input and waits for the child to finish.
    Either raises :class:`OutputError` with the child's message if it failed.
    """

    def __init__(self, path: Path, columns: Sequence[str]) -> None:
        self.path = path
        root = str(Path(__file__).resolve().parents[2])  # the tree this manager runs from
        code = (
            f"import sys; sys.path.insert(0, {root!r}); "
            "from mavform.outputs.rows_process import main; sys.exit(main())"
        )
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-c", code, str(path), _kind_of(columns)],
                stdin=subprocess.PIPE,
                bufsize=0,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.PIPE,
                close_fds=True,
            )
        except OSError as exc:
            raise OutputError(f"cannot start the rows process for {path}: {exc}") from exc
        assert self._proc.stdin is not None
        self._stdin = self._proc.stdin
        with contextlib.suppress(OSError, AttributeError):  # Linux only; best effort
            fcntl.fcntl(self._stdin.fileno(), fcntl.F_SETPIPE_SZ, PIPE_BYTES)
        self.closed = False

    def send(self, rows: Sequence[Sequence[object]]) -> None:
        """Hand over ``rows`` (each a list of values in the columns' order)."""
        if not rows:
            return
        data = memoryview(encode_rows(rows))
        fd = self._stdin.fileno()
        try:
            for _ in range(len(data) + 1):
                if not data:
                    return
                data = data[os.write(fd, data) :]
        except BrokenPipeError:
            raise OutputError(self._failure("stopped")) from None

    def close(self) -> None:
        """End the input; wait for the child to write every row it was sent (idempotent)."""
        if self.closed:
            return
        self.closed = True
        with contextlib.suppress(BrokenPipeError):
            self._stdin.close()
        try:
            code = self._proc.wait(timeout=CLOSE_DEADLINE_S)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
            raise OutputError(f"the rows process of {self.path} did not finish") from None
        if code != 0:
            raise OutputError(self._failure(f"exited {code}"))

    def _failure(self, what: str) -> str:
        err = b""
        if self._proc.stderr is not None:
            with contextlib.suppress(OSError, ValueError, subprocess.TimeoutExpired):
                self._proc.wait(timeout=5.0)  # a broken pipe: the child is leaving
                err = self._proc.stderr.read()
        last = err.decode("utf-8", "replace").strip().splitlines()[-1:]
        return f"the rows process of {self.path} {what}" + (f": {last[0]}" if last else "")


if __name__ == "__main__":
    sys.exit(main())
