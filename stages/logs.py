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
from stages.records import damaged_inputs, producer, write_record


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


def _damage_note(job, path=None) -> str:
    """What a failed job can say of its damaged pipeline inputs (``""`` if none).

    ``job``'s inputs, and ``path`` (the file an :class:`InputError` names), are looked up in
    the output records (:func:`stages.records.damaged_inputs`): ``"; <file> is damaged since
    rule <rule> wrote it (<how>): run the workflow again ..."``, or ``" (made by rule <rule>,
    unchanged since)"`` for a recorded ``path`` that is intact. The file that failed is hashed
    (``path``, or every input when no file is named); the other inputs are hashed only where
    their time moved.
    """
    if job is None:
        return ""
    try:  # the note must not hide the job's own error
        if path is None:
            damaged = damaged_inputs(job.input)
        else:
            damaged = damaged_inputs([path])
            others = [p for p in job.input if os.path.abspath(p) != os.path.abspath(path)]
            damaged += damaged_inputs(others, always_hash=False)
        made_by = producer(path) if path is not None and not damaged else None
    except Exception:
        return ""
    if made_by is not None:
        return f" (made by rule {made_by}, unchanged since)"
    if not damaged:
        return ""
    same = path is not None and os.path.abspath(path)
    named = [
        ("the file" if os.path.abspath(p) == same else p)
        + f" is damaged since rule {rule} wrote it ({detail})"
        for p, rule, detail in damaged
    ]
    if len(named) > 3:
        named = named[:3] + [f"{len(damaged) - 3} more damaged file(s)"]
    rules = ", ".join(sorted({rule for _, rule, _ in damaged}))
    return (
        "; " + "; ".join(named) + f": run the workflow again (snakemake all): it removes the "
        f"damaged file(s) and reruns rule {rules}"
    )


@contextlib.contextmanager
def stage_run(log_path=None, job=None, *, salvage=False, fingerprint=None):
    """Run a stage with a :class:`Progress`; bad input exits with its one-line message.

    Any :class:`InputError` is written to the log and to stderr as ``error: <message>`` and the
    process exits with status 1 (no traceback: the message names the file and the problem).
    Other exceptions keep their traceback, which also goes to the log.

    Parameters
    ----------
    log_path : path, optional
    job : snakemake.script.Snakemake, optional
        The job (a script's ``snakemake`` object). A job that succeeds records its outputs
        (:func:`stages.records.write_record`, with ``salvage`` and ``fingerprint``). A job
        that fails names the inputs that changed since their rule wrote them, and that rule
        (:func:`_damage_note`); an unexpected failure with a damaged input exits 1 with that
        one line (its traceback goes to the log only).
    """
    progress = Progress(log_path)
    try:
        yield progress
        if job is not None:
            wildcards = dict(job.wildcards.items())
            write_record(job.rule, job.output, wildcards, salvage=salvage, fingerprint=fingerprint)
    except InputError as exc:
        progress(f"error: {exc}{_damage_note(job, exc.path)}")
        progress.close()
        raise SystemExit(1) from None
    except Exception as exc:
        note = _damage_note(job)
        if note:
            progress(f"error: {type(exc).__name__}: {exc}{note}")
            progress("traceback:\n" + traceback.format_exc())
            progress.close()
            raise SystemExit(1) from None
        progress("error: unexpected failure\n" + traceback.format_exc())
        progress.close()
        raise
    progress.close()
