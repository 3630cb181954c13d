"""Reproduce the paper's simulation section (Case 1 and Case 2) into a folder:
the same as ``jaxsync reproduce --out DIR``.

    python scripts/reproduce_paper.py [DIR]     (default: out/)
"""

import sys

from jaxsync.reproduce import reproduce

if __name__ == "__main__":
    print(reproduce(sys.argv[1] if len(sys.argv) > 1 else "out", progress=True))
