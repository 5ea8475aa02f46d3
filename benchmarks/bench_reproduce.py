"""Per-stage throughput of a ``spacedex reproduce`` run, from its DIR/stages.json. Prints JSON.

    python benchmarks/bench_reproduce.py DIR

collect: episodes/min (and attempts), train: samples/s summed over both models, eval: trials/min
over both methods; wall seconds are summed over the invocations that did work (skips add 0).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from spacedex.reproduce import STAGES_FILE, stage_rates


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("dir", help="a spacedex reproduce --out directory")
    args = p.parse_args(argv)
    path = Path(args.dir) / STAGES_FILE
    if not path.is_file():
        print(
            f"bench_reproduce: {path} does not exist; run spacedex reproduce first", file=sys.stderr
        )
        return 2
    print(json.dumps(stage_rates(json.loads(path.read_text())), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
