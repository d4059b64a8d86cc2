"""Config checks beyond the JSON schema, and names the DAG needs at dry-run time.

The schema (``workflow/schemas/config.schema.yaml``) fixes types, ranges and defaults; this
module turns a failed schema validation into one line naming the key (:func:`schema_error`),
checks what a schema cannot (finite numbers, that a model folder exists, that names are known)
and answers questions the DAG must settle before any job runs, reading only small files. Every
error is one :class:`~stages.errors.InputError` line that names the config key (and the file,
where there is one).
"""

from __future__ import annotations

import json
import math
import os
import re
import string

from stages import layout
from stages.errors import InputError

#: Identity and expression names (the DAG's wildcard constraints in workflow/rules/common.smk).
IDENTITY_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9_\-]*")


def config_key(path) -> str:
    """Dotted name of a config key from its path of keys and list indices.

    ``("render", "camera", "distance", 1)`` is ``render.camera.distance[1]``.
    """
    out = ""
    for part in path:
        if isinstance(part, int) and not isinstance(part, bool):
            out += f"[{part}]"
        else:
            out += f".{part}" if out else str(part)
    return out


def _one_line(text: str, limit: int = 300) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 4] + " ..."


def schema_error(exc: BaseException) -> BaseException:
    """One-line :class:`InputError` naming the config key, from a failed schema validation.

    ``exc`` is a jsonschema ``ValidationError`` or the error that wraps it (as raised by
    ``snakemake.utils.validate``). An unknown key lists the known keys of its section. An
    error that carries no schema validation error is returned as it is.
    """
    from jsonschema.exceptions import ValidationError, best_match

    error, seen = exc, set()
    while error is not None and not isinstance(error, ValidationError) and id(error) not in seen:
        seen.add(id(error))
        error = error.__cause__ or error.__context__
    if not isinstance(error, ValidationError):
        return exc
    error = best_match([error])  # the branch of an anyOf that fits the value's type
    path = list(error.absolute_path)
    if (
        error.validator == "additionalProperties"
        and error.validator_value is False
        and isinstance(error.instance, dict)
    ):
        known = list(error.schema.get("properties", {}))
        patterns = list(error.schema.get("patternProperties", {}))
        extra = [
            k
            for k in error.instance
            if k not in known and not any(re.search(p, str(k)) for p in patterns)
        ]
        if extra:
            more = f" (and {', '.join(map(repr, extra[1:]))})" if extra[1:] else ""
            return InputError(
                f"config {config_key([*path, extra[0]])}: unknown key{more}; known: "
                + ", ".join(known)
            )
    where = config_key(path) or "(top level)"
    return InputError(f"config {where}: {_one_line(error.message)}")


def check_finite(config, path=()) -> None:
    """Every number in the config is finite: NaN or infinity anywhere is an :class:`InputError`
    naming its key (JSON-schema bounds let NaN through: every comparison with it is false)."""
    if isinstance(config, dict):
        for key, value in config.items():
            check_finite(value, (*path, key))
    elif isinstance(config, (list, tuple)):
        for i, value in enumerate(config):
            check_finite(value, (*path, i))
    elif isinstance(config, float) and not math.isfinite(config):
        raise InputError(f"config {config_key(path)}: {config} is not a finite number")


def check_config_file(path) -> None:
    """A config file that exists is a mapping of keys at its top level (else an
    :class:`InputError` naming the file). A missing file is left to Snakemake."""
    if not os.path.exists(path):
        return
    import yaml

    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read()
        try:
            data = json.loads(text)  # as Snakemake reads it: JSON first, then YAML
        except ValueError:
            data = yaml.load(text, Loader=yaml.FullLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        problem = getattr(exc, "problem", None) or exc
        raise InputError(
            f"config file is not valid YAML: {_one_line(problem, 200)}",
            path,
            None if mark is None else mark.line + 1,
        ) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read config file ({_one_line(exc, 200)})", path) from None
    if not isinstance(data, dict):
        found = "nothing" if data is None else f"a {type(data).__name__}"
        raise InputError(
            f"config file must hold a mapping of keys at its top level, found {found}", path
        )


def ict_index_path(model_cfg: dict) -> str:
    return os.path.join(model_cfg["path"], "FaceXModel", "vertex_indices.json")


def available_expressions(config: dict) -> list:
    """Expression names the configured model provides (no model build needed)."""
    model = config["model"]
    if model["source"] == "demo":
        from stages.facemodel.demo import EXPRESSION_NAMES

        return list(EXPRESSION_NAMES)
    path = ict_index_path(model)
    if not os.path.exists(path):
        raise InputError(
            "ICT-FaceKit model not found (model.path must be the folder holding FaceXModel/)",
            model["path"],
        )
    try:
        with open(path) as fh:
            return list(json.load(fh)["expressions"])
    except (OSError, ValueError, KeyError) as exc:
        raise InputError(f"cannot read the expression list ({exc})", path) from exc


#: UDIM skin tiles of each model source, known without building the model (checked by tests
#: against the built models' ``skin_tiles``): the DAG names per-tile files at dry-run time.
SKIN_TILES = {"demo": [1001], "ict": [1001, 1002]}


def skin_tiles(config: dict) -> list:
    """UDIM tiles that carry skin textures for the configured model."""
    return list(SKIN_TILES[config["model"]["source"]])


def model_expression_names(config: dict) -> list:
    """The expression shapes the face model is built with: ``model.expressions`` or all."""
    available = available_expressions(config)
    wanted = list(config["model"].get("expressions") or [])
    if not wanted:
        return available
    unknown = [n for n in wanted if n not in available]
    if unknown:
        raise InputError(
            f"config model.expressions: unknown expression(s) {unknown}; "
            f"the {config['model']['source']} model has: {', '.join(available)}"
        )
    if len(set(wanted)) != len(wanted):
        raise InputError(f"config model.expressions lists a name twice: {wanted}")
    return wanted


def posed_expressions(config: dict) -> dict:
    """Resolved ``{posed name: {shape: weight}}`` of the simulated scans (validated)."""
    from stages.simulate import DEFAULT_POSED_EXPRESSIONS, check_sim_config

    scans = config["scans"]
    posed = {**DEFAULT_POSED_EXPRESSIONS, **scans.get("posed", {})}
    names = list(scans["expressions"])
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise InputError(f"config scans.expressions lists {', '.join(map(repr, twice))} twice")
    if not names and scans["expression_identities"] > 0:
        raise InputError(
            f"config scans.expressions is empty, but scans.expression_identities is "
            f"{scans['expression_identities']}: list the posed expressions of the simulated "
            "expression scans, or set scans.expression_identities to 0 for a neutral-only library"
        )
    if scans["expression_identities"] > scans["identities"]:
        raise InputError(
            f"config scans.expression_identities ({scans['expression_identities']}) is larger "
            f"than scans.identities ({scans['identities']})"
        )
    try:
        return check_sim_config(
            model_expression_names(config),
            expressions=list(scans["expressions"]),
            n_identities=scans["identities"],
            n_with_expressions=scans["expression_identities"],
            texture_size=scans["texture_size"],
            posed=posed,
            mesh_format=scans["mesh_format"],
        )
    except InputError as exc:
        raise InputError(f"config scans: {exc}") from None


def showcase_settings(config: dict, expression_identities) -> tuple:
    """``(identity, {name: {shape: weight}})`` of the showcase figure, checked.

    ``(None, {})`` when the figure is off (``showcase.enabled`` or ``render_shards.enabled``
    false) or no identity has expression scans. The identity defaults to the first of
    ``expression_identities``; the expressions are simulator names or ``scans.posed``
    entries, whose shapes the model must have.
    """
    from stages.simulate import DEFAULT_POSED_EXPRESSIONS

    show = config["showcase"]
    if not (show["enabled"] and config["render_shards"]["enabled"] and expression_identities):
        return None, {}  # no figure (nothing to show without wrinkle maps from scans)
    posed = {**DEFAULT_POSED_EXPRESSIONS, **config["scans"].get("posed", {})}
    unknown = [e for e in show["expressions"] if e not in posed]
    if unknown:
        raise InputError(
            f"config showcase.expressions: unknown expression {unknown[0]!r}; known: "
            + ", ".join(posed)
        )
    shapes = set(model_expression_names(config))
    for name in show["expressions"]:
        missing = sorted(set(posed[name]) - shapes)
        if missing:
            raise InputError(
                f"config showcase.expressions: {name!r} needs shape(s) {', '.join(missing)} "
                "that the face model does not have"
            )
    identity = show["identity"]
    if identity is None:
        identity = expression_identities[0]
    elif identity not in expression_identities:
        raise InputError(
            f"config showcase.identity {identity!r} has no wrinkle maps from scans; "
            "identities with expression scans: " + ", ".join(expression_identities)
        )
    return identity, {e: dict(posed[e]) for e in show["expressions"]}


#: The simulated library's folder (``scans.source: demo``).
SIMULATED_ROOT = layout.SCANS


def scan_sources(config: dict) -> list:
    """``scans.source`` as a list: ``"demo"`` (the simulator) and scan library folders."""
    source = config["scans"]["source"]
    return [source] if isinstance(source, str) else list(source)


def identity_table(config: dict) -> list:
    """Rows ``{"identity", "index", "expressions", "root", "simulated"}`` of every identity,
    known at dry-run time.

    For the simulator the rows follow from the config; for a real scan library they are the
    library's folders (an identity's expressions are its scan folders other than ``neutral``).
    Several sources (``scans.source`` a list) give their rows in order; ``root`` is the folder
    an identity's scans are in (``results/scans`` for the simulator) and ``index`` counts over
    all of them (the simulated identities keep the simulator's own, the others follow).

    Raises
    ------
    InputError
        A layout problem (named), or one identity name in two sources.
    """
    rows = []
    for source in scan_sources(config):
        if source == "demo":
            from stages.simulate import identity_table as sim_table

            scans = config["scans"]
            posed = list(posed_expressions(config))
            table = sim_table(scans["identities"], scans["expression_identities"], posed)
            part = [
                {"identity": name, "index": i, "expressions": posed if has else [],
                 "root": SIMULATED_ROOT, "simulated": True}
                for i, (name, has) in enumerate(table)
            ]  # fmt: skip
        else:
            part = [{**r, "root": source, "simulated": False} for r in library_rows(source)]
        rows.extend(part)
    seen = {}
    for row in rows:
        other = seen.setdefault(row["identity"], row)
        if other is not row:
            where = "the simulated library" if other["simulated"] else other["root"]
            raise InputError(
                f"identity {row['identity']!r} is in two scan libraries ({where} and this one): "
                "identity names must be unique across scans.source",
                os.path.join(row["root"], row["identity"]) if not row["simulated"] else None,
            )
    # the simulated identities keep the simulator's indices (they seed its draws); the others
    # count on after them
    n_sim = sum(r["simulated"] for r in rows)
    later = iter(range(n_sim, n_sim + len(rows)))
    return [row if row["simulated"] else {**row, "index": next(later)} for row in rows]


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
    """The identity rows of a scan library folder (see :func:`identity_table`).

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


def coarse_user_masks(config: dict) -> dict | None:
    """``{tile: path}`` of the user coarse masks (``clean.coarse_user_mask``), or None.

    The pattern names the skin tile as ``{tile}`` (a plain path serves a one-tile model); it
    may hold no other field, and every tile's file must exist.
    """
    pattern = config["clean"]["coarse_user_mask"]
    if pattern is None:
        return None
    key = "config clean.coarse_user_mask"
    tiles = skin_tiles(config)
    try:
        fields = {f for _, f, _, _ in string.Formatter().parse(pattern) if f is not None}
    except ValueError as exc:
        raise InputError(f"{key}: {pattern!r} is not a valid path pattern ({exc})") from None
    other = sorted(fields - {"tile"})
    if other:
        raise InputError(f"{key}: {pattern!r} may name only {{tile}}, not {{{other[0]}}}")
    if not fields and len(tiles) > 1:
        raise InputError(
            f"{key}: {pattern!r} needs {{tile}}: the {config['model']['source']} model has "
            f"skin tiles {', '.join(map(str, tiles))}"
        )
    masks = {t: pattern.format(tile=t) if fields else pattern for t in tiles}
    for tile, path in masks.items():
        if not os.path.isfile(path):
            raise InputError(f"user coarse mask of skin tile {tile} does not exist ({key})", path)
    return masks


def check_config(config: dict) -> None:
    """Checks the schema cannot make; raises :class:`InputError` with one clear message.

    Runs after the schema validation (which fills in the defaults).
    """
    check_finite(config)
    model_expression_names(config)
    if "demo" in scan_sources(config):
        posed_expressions(config)
    from stages.clean import CleanParams
    from stages.register import check_params

    # the stages' own checks, their messages prefixed with the section (a ValueError or
    # TypeError of a value the schema let through is a config error as well)
    try:
        check_params(config["registration"]["params"])
    except (TypeError, ValueError) as exc:
        raise InputError(f"config registration.params: {exc}") from None
    from stages.register.gate import check_gate, check_on_fail

    check_gate(config["registration"].get("gate"))
    check_on_fail(config["registration"].get("on_fail"))
    try:
        CleanParams.from_dict(config["clean"]["params"])
    except (TypeError, ValueError) as exc:
        raise InputError(f"config clean.params: {exc}") from None
    coarse_user_masks(config)
    if config["render_shards"]["enabled"]:
        from stages.render.config import resolve_config

        try:
            resolve_config(config["render"])
        except (TypeError, ValueError) as exc:
            raise InputError(f"config render: {exc}") from None
