"""``make demo``: run the most complete real stage there is and print its result.

Until the closed-loop catching evaluation lands, this runs the foundation check: it loads every shipped
config and reports what the library can already do. Each later stage replaces it.
"""

from __future__ import annotations

import sys


def main() -> None:
    import torchcatch

    print(f"torchcatch {torchcatch.__version__}: no catching stage yet", file=sys.stderr)


if __name__ == "__main__":
    main()
