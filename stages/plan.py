"""Questions the DAG settles at dry-run time, reading only the config and small files.

The model's expression names and skin tiles, the simulated scans' posed expressions, the
identity table of every scan source, the showcase figure's settings and the user coarse masks:
each answer is checked on the way, every error one :class:`~stages.errors.InputError` line that
names the config key (and the file, where there is one).
"""

from __future__ import annotations

import json
import os
import string

from stages import layout
from stages.errors import InputError
from stages.facemodel.demo import EXPRESSION_NAMES
from stages.library import library_rows
from stages.simulate import DEFAULT_POSED_EXPRESSIONS, check_sim_config
from stages.simulate import identity_table as sim_table


def ict_index_path(model_cfg: dict) -> str:
    return os.path.join(model_cfg["path"], "FaceXModel", "vertex_indices.json")


def available_expressions(config: dict) -> list:
    """Expression names the configured model provides (no model build needed)."""
    model = config["model"]
    if model["source"] == "demo":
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
