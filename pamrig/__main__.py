"""``python -m pamrig``: the same command as ``pamrig``."""

import sys

try:
    from .cli import main
except KeyboardInterrupt:   # Ctrl-C while the command is still being loaded: nothing touched
    sys.stderr.write("interrupted\n")
    sys.exit(130)

if __name__ == "__main__":
    main(prog_name="pamrig")
