"""``make ui``: ``dagster dev`` that stops on Ctrl-C and on SIGINT/SIGTERM to its process group.

A shell that starts a command in the background (``make ui &``, an init script, a CI step)
starts it with SIGINT ignored, and ``dagster dev`` gives SIGTERM the handler SIGINT has: both
were then ignored, and the webserver, daemon and code server outlived every signal but
SIGKILL. This restores both signals' default handling, then becomes ``dagster dev``.
"""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path


def dagster_dev_argv(port: int, host: str = "127.0.0.1",
                     module: str = "h2r_pipeline.definitions") -> list[str]:
    """The ``dagster dev`` command line of this environment's ``dagster``."""
    dagster = Path(sys.executable).with_name("dagster")
    return [str(dagster), "dev", "-m", module, "-h", host, "-p", str(port)]


def main(argv: list[str] | None = None) -> None:
    """``python -m h2r_pipeline.dev_server [PORT [HOST]]``: exec ``dagster dev`` with SIGINT
    and SIGTERM at their defaults (an exec keeps ignored signals ignored, defaults default)."""
    args = sys.argv[1:] if argv is None else argv
    port = int(args[0]) if args else 3000
    host = args[1] if len(args) > 1 else "127.0.0.1"
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_DFL)
    command = dagster_dev_argv(port, host)
    os.execv(command[0], command)


if __name__ == "__main__":
    main()
