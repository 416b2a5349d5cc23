"""Run a Python script that SIGKILLs itself right before a chosen rename (a test helper).

Usage: ``python kill_before_replace.py <destination pattern> <nth> <script> [args ...]``.
Every writer of the pipeline publishes with ``os.replace`` (``storage/atomic.py``,
``storage/artifacts.py``); this wraps it so that the ``nth`` call whose destination matches
the ``fnmatch`` pattern kills the process before renaming: the write it belongs to is complete
in its hidden temporary, the rename has not happened. The kill point is therefore exact and
independent of machine speed. ``script`` then runs as ``__main__`` with ``args``.
"""

import fnmatch
import os
import runpy
import signal
import sys


def install(pattern: str, nth: int) -> None:
    """Wrap ``os.replace`` to SIGKILL this process before the ``nth`` matching rename."""
    replace = os.replace
    seen = {"n": 0}

    def killing_replace(src, dst, *args, **kwargs):
        if fnmatch.fnmatch(os.fspath(dst), pattern):
            seen["n"] += 1
            if seen["n"] == nth:
                sys.stdout.flush()
                os.kill(os.getpid(), signal.SIGKILL)
        return replace(src, dst, *args, **kwargs)

    os.replace = killing_replace


def main() -> None:
    pattern, nth, script, *args = sys.argv[1:]
    install(pattern, int(nth))
    sys.argv = [script, *args]
    sys.path.insert(0, os.path.dirname(os.path.abspath(script)))
    runpy.run_path(script, run_name="__main__")


if __name__ == "__main__":
    main()
