"""Logging for stage runs: progress lines to a rule's log file; notices also to stderr.

A job's progress stays in its log (``logs/<rule>/...``): the terminal shows Snakemake's own
progress, and of a stage's lines only its warnings and errors (a failed job's whole log is
printed by Snakemake's ``show-failed-logs``, set in the workflow profile).
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
import traceback

from stages.errors import InputError


def is_notice(message: str) -> bool:
    """Whether a progress line is a warning or an error (the lines echoed to stderr)."""
    head = message.lstrip().lower()
    return head.startswith(("error", "warning")) or ": warning:" in head or ": error:" in head


class Progress:
    """Callable that writes timestamped progress lines to a log file (and stderr).

    ``echo``: ``True`` echoes every line to stderr, ``False`` none, ``None`` (the default with
    a log file) only warnings and errors (:func:`is_notice`); without a log file every line
    is echoed.
    """

    def __init__(self, log_path=None, echo=None):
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
        echo = self._echo
        if echo is None:
            echo = self._fh is None or is_notice(message)
        if echo:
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
