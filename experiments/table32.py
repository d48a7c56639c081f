"""Thesis Table 3.2: patches on six built-in shapes and the real scans, with errors against ground truth.

Usage: python experiments/table32.py [--quick] [--meshes DIR] [--jobs N] [--out DIR]
"""

import sys

from toolkit.cli import main

if __name__ == "__main__":
    sys.exit(main(["reproduce", "--studies", "table32", *sys.argv[1:]]))
