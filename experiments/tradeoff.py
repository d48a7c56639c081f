"""Speed against accuracy: one-setting-at-a-time sweep, Pareto front, settings never worth it.

Usage: python experiments/tradeoff.py [--quick] [--meshes DIR] [--jobs N] [--out DIR]
"""

import sys

from toolkit.cli import main

if __name__ == "__main__":
    sys.exit(main(["tradeoff", *sys.argv[1:]]))
