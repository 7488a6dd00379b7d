"""``python -m craneassist.bridge.nodes NODE [options]``: one bridge node as a process."""

from __future__ import annotations

import sys

from craneassist.bridge.nodes import main


def _main() -> int:
    try:
        return main()
    except KeyboardInterrupt:
        return 130
    except ValueError as exc:  # every craneassist input error is a ValueError
        print(f"craneassist bridge: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(_main())
