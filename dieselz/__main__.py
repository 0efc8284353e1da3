"""``python -m dieselz``: the same command line as ``dieselz``."""

from .cli import run

if __name__ == "__main__":  # pragma: no cover - exercised through a subprocess in the tests
    run()
