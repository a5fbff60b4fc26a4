"""``python -m rig.sim [options]`` = ``rig emulator [options]``."""

import sys

from rig.cli import main

if __name__ == "__main__":
    sys.exit(main(["emulator", *sys.argv[1:]]))
