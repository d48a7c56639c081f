"""Stability at the extremes: accurate / flagged / clear error / FAILURE per case.

Usage: python experiments/stability.py [--quick] [--meshes DIR] [--jobs N] [--out DIR]
"""

import sys

from toolkit.cli import main

if __name__ == "__main__":
    sys.exit(main(["stability", *sys.argv[1:]]))
