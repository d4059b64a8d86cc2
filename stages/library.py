"""The scan library's layout: one folder per identity, its scan folders, their names.

A scan library is a folder of identity folders; each holds a ``neutral/`` scan folder and one
folder per expression scan (``truth/`` is ignored). :func:`library_rows` reads the identities
and their expressions from the folder listing alone, with every layout problem an
:class:`~stages.errors.InputError` naming the folder.
"""

from __future__ import annotations

import os
import re

from stages.errors import InputError

#: Identity and expression names (the DAG's wildcard constraints in workflow/rules/common.smk).
IDENTITY_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_\-]*")


def _identity_row(root: str, name: str, index: int) -> dict:
    """One identity folder's row; InputError for a layout problem (names the folder)."""
    folder = os.path.join(root, name)
    entries = sorted(os.listdir(folder))
    for e in entries:
        path = os.path.join(folder, e)
        if os.path.islink(path) and not os.path.exists(path):
            raise InputError("broken or looping symbolic link in the identity folder", path)
    scans = [e for e in entries if os.path.isdir(os.path.join(folder, e)) and e != "truth"]
    if "neutral" not in scans:
        variants = [e for e in scans if e.lower() == "neutral"]
        hint = f" (found {variants[0]}/: names are case-sensitive)" if variants else ""
        raise InputError(f"identity folder has no neutral/ scan{hint}", folder)
    seen: dict[str, str] = {}
    for scan in scans:
        other = seen.setdefault(scan.lower(), scan)
        if other != scan:
            raise InputError(
                f"scan folders {other!r} and {scan!r} differ only in case (names are "
                "case-sensitive; one folder per expression)",
                os.path.join(folder, scan),
            )
    expressions = [e for e in scans if e != "neutral"]
    for scan in [name, *expressions]:
        if not IDENTITY_NAME.fullmatch(scan):
            where = folder if scan == name else os.path.join(folder, scan)
            raise InputError(
                f"folder name {scan!r} is not a valid identity or expression name (letters, "
                "digits, '_' and '-', starting with a letter or digit)",
                where,
            )
    return {"identity": name, "index": index, "expressions": expressions}


def library_rows(root, problems: list | None = None) -> list:
    """The identity rows of a scan library folder (see :func:`stages.plan.identity_table`).

    With ``problems`` (a list), every layout problem is appended to it as an
    :class:`InputError` and the identities without one are returned; without it the first
    problem is raised.
    """
    root = os.fspath(root)
    errors: list = []
    rows: list = []
    if not os.path.isdir(root):
        errors.append(InputError("scan library folder does not exist (config scans.source)", root))
    else:
        for i, name in enumerate(sorted(os.listdir(root))):  # identities: a folder listing
            folder = os.path.join(root, name)
            if os.path.islink(folder) and not os.path.exists(folder):
                errors.append(InputError("broken or looping symbolic link in the library", folder))
                continue
            if not os.path.isdir(folder) or name.startswith("."):
                continue
            try:
                rows.append(_identity_row(root, name, i))
            except InputError as exc:
                errors.append(exc)
        if not rows and not errors:
            errors.append(InputError("scan library holds no identity folders", root))
    seen = {}
    for row in rows:  # distinct on Linux, one folder on macOS/Windows and in most archives
        other = seen.setdefault(row["identity"].lower(), row["identity"])
        if other != row["identity"]:
            errors.append(
                InputError(
                    f"identity names {other!r} and {row['identity']!r} differ only in case "
                    "(duplicate identity)",
                    root,
                )
            )
    if problems is None:
        if errors:
            raise errors[0]
        return rows
    problems.extend(errors)
    return rows
