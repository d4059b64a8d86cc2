"""``python -m stages.dataset export SHARD... --out DIR`` (see :func:`stages.dataset.main`)."""

from stages.dataset.export import main

if __name__ == "__main__":
    raise SystemExit(main(prog="python -m stages.dataset"))
