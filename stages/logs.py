"""Logging for stage runs: progress lines to a rule's log file and to stderr."""

from __future__ import annotations

import contextlib
import os
import sys
import time
import traceback

from stages.errors import InputError


class Progress:
    """Callable that writes timestamped progress lines to a log file (and stderr)."""

    def __init__(self, log_path=None, echo=True):
        self._fh = None
        if log_path:
            os.makedirs(os.path.dirname(os.path.abspath(log_path)) or ".", exist_ok=True)
            self._fh = open(log_path, "w", encoding="utf-8")
        self._echo = echo
        self._start = time.perf_counter()

    def __call__(self, message: str) -> None:
        line = f"[{time.perf_counter() - self._start:8.2f} s] {message}"
        if self._fh:
            self._fh.write(line + "\n")
            self._fh.flush()
        if self._echo:
            print(line, file=sys.stderr, flush=True)

    def close(self):
        if self._fh:
            self._fh.close()
            self._fh = None


@contextlib.contextmanager
def stage_run(log_path=None):
    """Run a stage with a :class:`Progress`; bad input exits with its one-line message.

    Any :class:`InputError` is written to the log and to stderr as ``error: <message>`` and the
    process exits with status 1 (no traceback: the message names the file and the problem).
    Other exceptions keep their traceback, which also goes to the log.
    """
    progress = Progress(log_path)
    try:
        yield progress
    except InputError as exc:
        progress(f"error: {exc}")
        progress.close()
        raise SystemExit(1) from None
    except Exception:
        progress("error: unexpected failure\n" + traceback.format_exc())
        progress.close()
        raise
    progress.close()
