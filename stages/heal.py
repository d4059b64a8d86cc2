"""Healing when the workflow loads: damaged outputs are made again, stale temporaries removed.

Every job records what it wrote (:mod:`stages.records`). When the workflow loads (the
Snakefile calls :func:`heal_workflow` in Snakemake's main process), each recorded file is
checked: a file whose size changed, or whose bytes changed (hashed only when its time moved),
is damaged. Its output is removed, so Snakemake reruns the rule that makes it; a job that
reuses its intact files (a render shard) has its folders moved aside instead
(:func:`stages.records.salvage_path`). A dry run, or a run while another holds the working
directory's lock, changes nothing and says what a run would do.

Temporaries: a job's own temporary folder (``TMPDIR``, :func:`job_tmpdir`) lies under
:data:`JOB_TMP`, which a run removes when it starts (no job is running then: the lock is
free). Snakemake's own temporary folder (``snakemake*`` in the system's) is labelled with its
process (:func:`claim`); a run removes those whose process has ended (:func:`remove_dead`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import shutil
import socket
import tempfile

from stages.records import (
    RECORDS,
    damaged_entries,
    job_key,
    read_records,
    reseal,
    salvage_path,
)

#: Parent of every job's own temporary folder (relative to the working directory).
JOB_TMP = os.path.join(".snakemake", "tmp")
#: Snakemake's lock folder: a file there means a run is going on (or was killed: --unlock).
LOCKS = os.path.join(".snakemake", "locks")
#: The label :func:`claim` writes into Snakemake's own temporary folder.
OWNER = "tension-wrinkles-owner.json"


def job_tmpdir(rule: str, wildcards: dict) -> str:
    """The job's own temporary folder: ``<cwd>/.snakemake/tmp/<rule>/<job key>`` (absolute).

    See :func:`stages.records.job_key`.
    """
    return os.path.abspath(os.path.join(JOB_TMP, rule, job_key(wildcards)))


def locked() -> bool:
    """Whether Snakemake's lock folder holds a lock (a run going on, or a killed one's)."""
    try:
        with os.scandir(LOCKS) as entries:
            return any(entries)
    except FileNotFoundError:
        return False


@dataclasses.dataclass(frozen=True)
class Healed:
    """An output removed (or moved aside) because a file of it was damaged.

    ``output`` is the declared output, ``rule`` and ``wildcards`` the job that makes it.
    """

    output: str
    rule: str
    wildcards: dict


def _remove_damaged(record, damaged) -> list:
    """Remove what ``damaged`` (``[(entry, detail)]``) spoils of ``record``'s outputs.

    A directory output goes whole (Snakemake reruns a job for a missing output only). A
    ``salvage`` record's directory outputs are all moved aside instead, for the job to reuse
    what is intact. Returns the removed outputs (:class:`Healed`).
    """
    hit = sorted({entry.output for entry, _ in damaged})
    removed = []
    for index, (output, is_dir) in enumerate(record.outputs):
        if not os.path.lexists(output):
            continue
        if record.salvage and is_dir:
            aside = salvage_path(output)
            shutil.rmtree(aside, ignore_errors=True)
            os.replace(output, aside)
        elif index in hit and is_dir:
            shutil.rmtree(output, ignore_errors=True)
        elif index in hit:
            os.remove(output)
        else:
            continue
        removed.append(Healed(output, record.rule, dict(record.wildcards)))
    return removed


def _line(entry, rule: str, detail: str, mode: str, salvage: bool) -> str:
    what = f"{entry.path}: damaged since rule {rule} wrote it ({detail})"
    if mode == "act":
        if salvage:
            return (
                f"{what}: its job's folders were moved aside and rule {rule} runs again; "
                "it makes again only the damaged files"
            )
        return f"{what}: removed, rule {rule} makes it again"
    if mode == "dry-run":
        return f"{what}: a run without --dry-run removes it and reruns rule {rule}"
    return (
        f"{what}: left in place while the working directory is locked (a run is going on, "
        f"or a killed one left its lock: snakemake --unlock); the next run reruns rule {rule}"
    )


def heal_outputs(mode: str, root=RECORDS) -> tuple:
    """Check every record: ``(lines, healed, rules)``.

    One line per damaged file (:func:`_line`); ``rules``: the rules that wrote them, sorted.
    ``mode``: ``"act"`` removes damaged outputs (``healed``: :class:`Healed` each) and
    rewrites the time of files found unchanged, so they are not hashed again; ``"dry-run"``
    and ``"locked"`` change nothing (``healed`` is empty).
    """
    lines, healed, rules = [], [], set()
    for record in read_records(root):
        damaged, touched = damaged_entries(record)
        if touched and mode == "act":
            reseal(record, touched)
        if not damaged:
            continue
        if mode == "act":
            healed += _remove_damaged(record, damaged)
        lines += [_line(e, record.rule, d, mode, record.salvage) for e, d in damaged]
        rules.add(record.rule)
    return lines, healed, sorted(rules)


# ------------------------------------------------------------------------- temporary folders
def _start_time(pid: int):
    """A process's start time (clock ticks since boot; Linux ``/proc``), or None."""
    try:
        with open(f"/proc/{int(pid)}/stat", encoding="ascii", errors="replace") as fh:
            return int(fh.read().rsplit(")", 1)[1].split()[19])
    except (OSError, ValueError, IndexError):
        return None


def _alive(pid: int, start) -> bool:
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    now = _start_time(pid)
    return start is None or now is None or now == start  # a reused pid started later


def claim(folder) -> None:
    """Label Snakemake's own temporary ``folder`` with this process (for :func:`remove_dead`)."""
    label = {"pid": os.getpid(), "start": _start_time(os.getpid()), "host": socket.gethostname()}
    with contextlib.suppress(OSError):
        with open(os.path.join(os.fspath(folder), OWNER), "w", encoding="utf-8") as fh:
            json.dump(label, fh)


def remove_dead(system_tmp=None) -> list:
    """Remove the ``snakemake*`` temporary folders labelled by a process that has ended.

    Only folders that :func:`claim` labelled on this host are considered; returns them.
    """
    system_tmp = os.fspath(system_tmp or tempfile.gettempdir())
    host, removed = socket.gethostname(), []
    with contextlib.suppress(OSError):
        for entry in os.scandir(system_tmp):
            if not (entry.name.startswith("snakemake") and entry.is_dir(follow_symlinks=False)):
                continue
            try:
                with open(os.path.join(entry.path, OWNER), encoding="utf-8") as fh:
                    label = json.load(fh)
                dead = label["host"] == host and not _alive(label["pid"], label.get("start"))
            except (OSError, ValueError, KeyError, TypeError):
                continue
            if dead:
                shutil.rmtree(entry.path, ignore_errors=True)
                removed.append(entry.path)
    return removed


def remove_job_tmp() -> list:
    """Remove every job's temporary folder (:data:`JOB_TMP`).

    Returns what killed jobs left there (the folders' contents; a job that ended leaves its
    folder empty).
    """
    left = []
    with contextlib.suppress(FileNotFoundError):
        for rule in os.scandir(JOB_TMP):
            for job in os.scandir(rule.path) if rule.is_dir() else ():
                with contextlib.suppress(OSError):
                    left += [e.path for e in os.scandir(job.path)]
                shutil.rmtree(job.path, ignore_errors=True)
    return left


def heal_workflow(dry_run: bool, snakemake_tmp=None, root=RECORDS) -> tuple:
    """What the workflow does when it loads (Snakemake's main process): ``(lines, healed)``.

    Damaged outputs are removed (:func:`heal_outputs`; ``healed`` lists them, for the
    workflow to request again: Snakemake remakes a missing intermediate file only for a job
    that needs it). Unless this is a dry run or the working directory is locked, the
    temporaries of killed runs are removed too. ``snakemake_tmp`` (this process's Snakemake
    temporary folder) is labelled (:func:`claim`).
    """
    if snakemake_tmp is not None:
        claim(snakemake_tmp)
    mode = "dry-run" if dry_run else "locked" if locked() else "act"
    lines, healed, rules = heal_outputs(mode, root)
    if lines and mode == "dry-run":
        lines.append(
            f"{len(lines)} damaged file(s): a run without --dry-run reruns rule(s) "
            f"{', '.join(rules)} and what depends on them (this plan does not show those jobs)"
        )
    if mode == "act":
        stale = remove_job_tmp() + remove_dead()
        if stale:
            lines.append(
                f"removed {len(stale)} temporary file(s) or folder(s) that killed runs left"
            )
    return lines, healed
