"""Output records: what each job wrote, so that a damaged output is found and made again.

A job that succeeds writes one record (:func:`write_record`) listing every file of its outputs
(the files inside a ``directory()`` output too) with its size, modification time and sha256.
Reading a record back is cheap: a file whose size and modification time are the recorded ones
is taken as intact, and only a file whose time moved is hashed (:func:`check_entry`).
:mod:`stages.heal` checks every record when the workflow loads; :func:`damaged_inputs` tells a
failing job which of its inputs changed since their rule wrote them.

Records live in :data:`RECORDS` (``.snakemake/records/<rule>/<wildcards>.json``, relative to
the working directory, which is a job's current directory). A record is JSON: the job's
``rule``, ``wildcards`` and declared ``outputs`` (``[path, is_directory]``), then ``files``
(``[name, size, mtime_ns, output index]``, ``name`` relative to a directory output, ``""`` for
a file output) and ``sha256``, the files' digests in that order in one string: the load-time
check reads sizes and times only, so a render shard's thousands of files stay cheap to read.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import shutil
import time
import typing
import urllib.parse

from stages.io import write_text

#: Folder of the records, relative to the working directory.
RECORDS = os.path.join(".snakemake", "records")
#: The file Snakemake adds to a ``directory()`` output after the job (its time stamp): not a
#: file the job wrote, so not recorded.
SNAKEMAKE_TIMESTAMP = ".snakemake_timestamp"
#: Snakemake touches a job's file outputs once it sees the job finish (after the record was
#: written): a file of the recorded size whose time lies within this long after the record
#: is taken as touched, not changed. A later time is checked by hashing the file.
TOUCH_GRACE_NS = 10 * 60 * 10**9
#: Record format version (a record of another version is ignored).
VERSION = 1


class Entry(typing.NamedTuple):
    """One recorded file: its path, size, modification time, sha256, output and row index."""

    path: str
    size: int
    mtime_ns: int
    sha256: str
    output: int
    row: int


@dataclasses.dataclass
class Record:
    """What one job wrote.

    Attributes
    ----------
    path : str
        The record's own file.
    rule : str
    outputs : list of (str, bool)
        The job's declared outputs and whether each is a directory.
    rows : list of list
        The recorded files as read: ``[name, size, mtime_ns, output index]`` each
        (:meth:`entry` and :attr:`entries` give them as :class:`Entry`).
    digests : str
        The files' sha256 (64 hex digits each, in the order of ``rows``).
    recorded_ns : int
        When the record was written (``time.time_ns()``).
    salvage : bool
        The job can reuse intact files of its earlier outputs: healing moves its directory
        outputs aside (:func:`salvage_path`) instead of removing them.
    fingerprint : str or None
        The job's :func:`fingerprint` of its inputs and parameters.
    wildcards : dict
        The job's wildcards (name -> value).
    """

    path: str
    rule: str
    outputs: list
    rows: list
    digests: str
    recorded_ns: int
    salvage: bool = False
    fingerprint: str | None = None
    wildcards: dict = dataclasses.field(default_factory=dict)

    def file_path(self, row) -> str:
        """The path of a row's file."""
        name, output = row[0], self.outputs[row[3]][0]
        return os.path.join(output, name) if name else output

    def entry(self, i: int) -> Entry:
        """The ``i``-th recorded file."""
        name, size, mtime_ns, output = self.rows[i]
        path = self.file_path(self.rows[i])
        return Entry(path, size, mtime_ns, self.digests[64 * i : 64 * i + 64], output, i)

    @property
    def entries(self) -> list:
        """The recorded files (:class:`Entry` each)."""
        return [self.entry(i) for i in range(len(self.rows))]


def sha256(path) -> str:
    """Hex sha256 of a file's bytes."""
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def job_key(wildcards: dict) -> str:
    """A job's name among its rule's jobs: ``name=value`` pairs by name, ``job`` if none."""
    key = ",".join(f"{k}={v}" for k, v in sorted(wildcards.items())) or "job"
    return urllib.parse.quote(key, safe="=,-_.")


def record_path(rule: str, wildcards: dict, root=RECORDS) -> str:
    """``<root>/<rule>/<job key>.json`` (:func:`job_key`)."""
    return os.path.join(os.fspath(root), rule, job_key(wildcards) + ".json")


def output_files(output) -> list:
    """The files of one output: itself, or every file under a directory (sorted)."""
    output = os.fspath(output)
    if not os.path.isdir(output):
        return [output]
    files = []
    for folder, dirs, names in os.walk(output):
        dirs.sort()
        files += [os.path.join(folder, n) for n in sorted(names) if n != SNAKEMAKE_TIMESTAMP]
    return files


def write_record(
    rule: str,
    outputs,
    wildcards: dict,
    *,
    root=RECORDS,
    salvage: bool = False,
    fingerprint: str | None = None,
) -> str:
    """Record every file of a finished job's ``outputs``; returns the record's path.

    A missing output is left out (Snakemake reports it as missing itself).
    """
    declared, rows, digests = [], [], []
    for output in map(os.fspath, outputs):
        if not os.path.exists(output):
            continue
        is_dir = os.path.isdir(output)
        declared.append([output, is_dir])
        for path in output_files(output):
            st = os.stat(path)
            name = os.path.relpath(path, output) if is_dir else ""
            rows.append([name, st.st_size, st.st_mtime_ns, len(declared) - 1])
            digests.append(sha256(path))
    doc = {
        "version": VERSION,
        "rule": rule,
        "wildcards": {k: str(v) for k, v in sorted(wildcards.items())},
        "recorded_ns": time.time_ns(),
        "salvage": bool(salvage),
        "fingerprint": fingerprint,
        "outputs": declared,
        "files": rows,
        "sha256": "".join(digests),
    }
    path = record_path(rule, wildcards, root)
    _write(path, doc)
    return path


def _write(path, doc: dict) -> None:
    write_text(path, json.dumps(doc, separators=(",", ":")) + "\n")


def read_record(path) -> Record | None:
    """The record at ``path``; ``None`` if it is missing, unreadable or of another version."""
    try:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh)
        if doc.get("version") != VERSION:
            return None
        return Record(
            path=os.fspath(path),
            rule=str(doc["rule"]),
            outputs=[(str(p), bool(d)) for p, d in doc["outputs"]],
            rows=doc["files"],
            digests=str(doc["sha256"]),
            recorded_ns=int(doc["recorded_ns"]),
            salvage=bool(doc.get("salvage", False)),
            fingerprint=doc.get("fingerprint"),
            wildcards={str(k): str(v) for k, v in doc.get("wildcards", {}).items()},
        )
    except (OSError, ValueError, KeyError, TypeError):
        return None


def read_records(root=RECORDS):
    """Every readable record under ``root`` (rules, then records, by name)."""
    root = os.fspath(root)
    try:
        rules = sorted(e.path for e in os.scandir(root) if e.is_dir())
    except FileNotFoundError:
        return
    for folder in rules:
        for name in sorted(os.listdir(folder)):
            if name.endswith(".json") and not name.startswith("."):
                record = read_record(os.path.join(folder, name))
                if record is not None:
                    yield record


def check_entry(entry: Entry, record: Record, *, always_hash: bool = False) -> tuple:
    """``(state, detail)`` of one recorded file now.

    ``state`` is ``"ok"``, ``"missing"``, ``"damaged"`` (``detail`` says how) or ``"touched"``
    (taken as unchanged at a later time: ``detail`` is that time, for :func:`reseal`). Size
    first; the file is hashed only when its time is neither the recorded one nor within
    :data:`TOUCH_GRACE_NS` after the record (Snakemake's touch), or when ``always_hash``.
    """
    try:
        st = os.stat(entry.path)
    except FileNotFoundError:
        return "missing", None
    if st.st_size != entry.size:
        return "damaged", f"{st.st_size} bytes, {entry.size} written"
    now = st.st_mtime_ns
    if not always_hash:
        if now == entry.mtime_ns:
            return "ok", None
        if 0 <= entry.mtime_ns <= now <= record.recorded_ns + TOUCH_GRACE_NS:
            return "touched", now
    try:
        digest = sha256(entry.path)
    except OSError as exc:
        return "damaged", f"unreadable: {exc.strerror or exc}"
    if digest != entry.sha256:
        return "damaged", "same size, other bytes than written (sha256)"
    return ("ok", None) if now == entry.mtime_ns else ("touched", now)


def damaged_entries(record: Record, *, always_hash: bool = False, rows=None) -> tuple:
    """``(damaged, touched)`` of a record: ``[(entry, detail)]`` each.

    A missing file counts as damaged when it belongs to a directory output that still exists
    (a declared file that is missing is Snakemake's to rerun). ``rows``: check only these row
    indices (default all).
    """
    damaged, touched = [], []
    stat, join = os.stat, os.path.join
    outputs = [o for o, _ in record.outputs]
    for i in range(len(record.rows)) if rows is None else rows:
        name, size, mtime_ns, output = record.rows[i]
        if not always_hash:  # the common case, without a call: same size and time
            try:
                st = stat(join(outputs[output], name) if name else outputs[output])
                if st.st_size == size and st.st_mtime_ns == mtime_ns:
                    continue
            except OSError:
                pass
        entry = record.entry(i)
        state, detail = check_entry(entry, record, always_hash=always_hash)
        if state == "damaged":
            damaged.append((entry, detail))
        elif state == "touched":
            touched.append((entry, detail))
        elif state == "missing" and record.outputs[output][1] and os.path.isdir(outputs[output]):
            damaged.append((entry, "missing from its folder"))
    return damaged, touched


def _rewrite_times(record: Record, times: dict) -> None:
    """Rewrite ``record`` with ``times`` (row index -> recorded mtime_ns)."""
    with open(record.path, encoding="utf-8") as fh:
        doc = json.load(fh)
    for i, t in times.items():
        doc["files"][i][2] = t
    _write(record.path, doc)


def reseal(record: Record, touched) -> None:
    """Rewrite ``record`` with the new times of files found unchanged (``touched``)."""
    _rewrite_times(record, {e.row: t for e, t in touched})


def mark_suspect(record: Record, entries) -> None:
    """Make the next check hash ``entries`` of ``record`` (their recorded time set to -1).

    For a damage that kept a file's size and time, found by a job that read the file.
    """
    with contextlib.suppress(OSError, ValueError, KeyError, IndexError):
        _rewrite_times(record, {e.row: -1 for e in entries})


def _same(a: str, b: str) -> bool:
    return os.path.abspath(a) == os.path.abspath(b)


def damaged_inputs(paths, root=RECORDS, *, always_hash: bool = True) -> list:
    """The recorded pipeline files among ``paths`` that changed since their rule wrote them.

    A path may be a declared output (file or directory: all its files are checked). Every
    file is hashed, or with ``always_hash=False`` only those whose time moved
    (:func:`check_entry`). Returns ``[(path, rule, detail)]``; damaged files are marked for
    the next check (:func:`mark_suspect`).
    """
    wanted = {os.path.abspath(os.fspath(p)) for p in paths if p is not None}
    found = []
    for record in read_records(root):
        hits = {i for i, (out, _) in enumerate(record.outputs) if os.path.abspath(out) in wanted}
        rows = [
            i
            for i, row in enumerate(record.rows)
            if row[3] in hits or os.path.abspath(record.file_path(row)) in wanted
        ]
        if not rows:
            continue
        damaged, _ = damaged_entries(record, always_hash=always_hash, rows=rows)
        if damaged:
            mark_suspect(record, [e for e, _ in damaged])
        found += [(e.path, record.rule, detail) for e, detail in damaged]
    return found


def producer(path, root=RECORDS) -> str | None:
    """The rule whose record lists ``path`` (a file it wrote, or one of its outputs), or None."""
    wanted = os.path.abspath(os.fspath(path))
    for record in read_records(root):
        if any(os.path.abspath(o) == wanted for o, _ in record.outputs) or any(
            os.path.abspath(e.path) == wanted for e in record.entries
        ):
            return record.rule
    return None


def salvage_path(output: str) -> str:
    """Where healing moves a directory output aside: ``<parent>/.<name>.salvage``."""
    output = os.path.normpath(os.fspath(output))
    return os.path.join(os.path.dirname(output), f".{os.path.basename(output)}.salvage")


def fingerprint(files, params: dict) -> str:
    """sha256 of ``params`` (JSON) and each file's path, size and modification time.

    Any rewritten input or changed parameter gives another fingerprint (conservative: a
    rewrite with the same bytes does too).
    """
    rows = []
    for path in sorted({os.fspath(p) for p in files}):
        try:
            st = os.stat(path)
            rows.append([path, st.st_size, st.st_mtime_ns])
        except FileNotFoundError:
            rows.append([path, None, None])
    text = json.dumps({"params": params, "files": rows}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def salvaged(rule: str, wildcards: dict, outputs, current: str, root=RECORDS) -> dict:
    """The intact files a healed job can reuse, by output: ``{output: (folder, {name: sha256})}``.

    Only where healing moved the job's directory outputs aside (:func:`salvage_path`) and the
    job's record has the ``current`` fingerprint; otherwise the moved folders are removed and
    the result is empty. ``name`` is relative to the output folder; the caller verifies each
    file's sha256 before it reuses it.
    """
    folders = {os.fspath(o): salvage_path(o) for o in outputs}
    present = {o: f for o, f in folders.items() if os.path.isdir(f)}
    if not present:
        return {}
    record = read_record(record_path(rule, wildcards, root))
    if record is None or record.fingerprint is None or record.fingerprint != current:
        for folder in present.values():
            shutil.rmtree(folder, ignore_errors=True)
        return {}
    out = {}
    for index, (output, _) in enumerate(record.outputs):
        key = next((o for o in present if _same(o, output)), None)
        if key is None:
            continue
        files = {record.rows[e.row][0]: e.sha256 for e in record.entries if e.output == index}
        out[key] = (present[key], files)
    return out
