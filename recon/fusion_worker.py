"""The TSDF volume's worker process: ``python -m tunnelbot.recon.fusion_worker FD``.

It holds one :class:`~.fusion._Grid` and answers the tuples :class:`~.fusion._GridProcess` sends
over the socket ``FD``, in order: ``("ok", value)`` or ``("error", text)``. It exits when the
socket closes (the parent closed the volume, or died), and ignores SIGINT and SIGTERM: a Ctrl-C in
the terminal or a service manager's stop reaches the whole process group, and the parent, which
handles them, closes the socket when it is done.
"""

from __future__ import annotations

import signal
import sys
from multiprocessing.connection import Connection

from .errors import ReconError
from .fusion import _Grid


def serve(conn: Connection) -> int:
    grid: _Grid | None = None
    failed: str | None = None
    while True:
        try:
            op, *args = conn.recv()
        except (EOFError, OSError):
            return 0
        try:
            if failed is not None:  # every later answer repeats why the volume is unusable
                raise ReconError(failed)
            if op == "init":
                grid = _Grid(*args)
                value = None
            elif grid is None:
                raise ReconError(f"TSDF fusion worker: {op!r} before init")
            elif op == "integrate":
                grid.integrate(*args)
                value = None
            elif op in ("point_cloud", "mesh"):
                value = getattr(grid, op)()
            else:
                raise ReconError(f"TSDF fusion worker: unknown request {op!r}")
            answer = ("ok", value)
        except ReconError as err:
            failed = failed or str(err)
            answer = ("error", str(err))
        except Exception as err:
            failed = f"TSDF fusion worker: internal error: {type(err).__name__}: {err}"
            answer = ("error", failed)
        try:
            conn.send(answer)
        except OSError:
            return 0


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    return serve(Connection(int(args[0])))


if __name__ == "__main__":
    sys.exit(main())
