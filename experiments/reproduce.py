"""Every study (Tables 3.1-3.3, comparison, trade-off, stability) into one report.

Usage: python experiments/reproduce.py [--quick] [--meshes DIR] [--jobs N] [--out DIR]
"""

import sys

from toolkit.cli import main

if __name__ == "__main__":
    sys.exit(main(["reproduce", *sys.argv[1:]]))
