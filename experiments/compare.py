"""Estimator comparison: three-curve estimator vs degree-2/4 osculating jets vs libigl, against exact truth.

Usage: python experiments/compare.py [--quick] [--meshes DIR] [--jobs N] [--out DIR]
"""

import sys

from toolkit.cli import main

if __name__ == "__main__":
    sys.exit(main(["reproduce", "--studies", "compare", *sys.argv[1:]]))
