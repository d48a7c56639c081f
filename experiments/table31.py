"""Thesis Table 3.1: plain vs regularised patch at a bottle neck (built-in bottle, YCB mustard bottle).

Usage: python experiments/table31.py [--quick] [--meshes DIR] [--jobs N] [--out DIR]
"""

import sys

from toolkit.cli import main

if __name__ == "__main__":
    sys.exit(main(["reproduce", "--studies", "table31", *sys.argv[1:]]))
