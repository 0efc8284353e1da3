"""``python -m dieselz``: the same command line as ``dieselz``."""

from .cli import main

if __name__ == "__main__":  # pragma: no cover - exercised through a subprocess in the tests
    main(prog_name="dieselz")
