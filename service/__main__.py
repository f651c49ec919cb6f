"""``python -m service`` is the ``fracture`` command."""

from .cli import entry

if __name__ == "__main__":
    entry()
