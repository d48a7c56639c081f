"""Thesis Table 3.3: accuracy of the sampled data against the mesh model (Section 3.4.1).

Usage: python experiments/table33.py [--quick] [--meshes DIR] [--jobs N] [--out DIR]
"""

import sys

from toolkit.cli import main

if __name__ == "__main__":
    sys.exit(main(["reproduce", "--studies", "table33", *sys.argv[1:]]))
