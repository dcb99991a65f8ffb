"""``python -m pamrig``: the same command as ``pamrig``."""

from .cli import main

if __name__ == "__main__":
    main(prog_name="pamrig")
