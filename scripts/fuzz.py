"""The hostile-input campaign's long profile: random cases for a given time; every case that
breaks the contract is saved under tests/fuzz/regressions/ (the test suite replays them).

    python scripts/fuzz.py --minutes 10 [--seed N] [--json FILE]

Prints the counts per mutation kind and container and the exits by code; ``--json`` writes them.
The contract and the mutations: ``tests/fuzz/campaign.py`` and ``docs/reliability.md``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "fuzz"))
sys.path.insert(0, str(ROOT))
import campaign as c  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=5.0, help="how long to run")
    ap.add_argument("--seed", type=int, default=int(time.time()), help="seed of the case stream")
    ap.add_argument("--json", type=Path, help="write the counts here")
    ap.add_argument("--regressions", type=Path, default=ROOT / "tests" / "fuzz" / "regressions")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    work_root = Path(tempfile.mkdtemp(prefix="scanloc-fuzz-"))
    try:
        bases = c.make_bases(work_root / "bases")
        tried: Counter[str] = Counter()
        exits: Counter[str] = Counter()
        failing: list[str] = []
        deadline = time.monotonic() + 60 * args.minutes
        n = 0
        while time.monotonic() < deadline:
            case = c.random_case(rng)
            work = work_root / f"case{n}"
            work.mkdir()
            outcomes = c.run_case(case, bases, work)
            shutil.rmtree(work, ignore_errors=True)
            n += 1
            tried[f"{case.pipeline}: {case.kind} / {case.container}"] += 1
            found = []
            for o in outcomes:
                exits[f"{o.command.split(' (')[0]}: exit {o.exit_code}"] += 1
                found += [f"{o.command}: {v}" for v in c.violations(o, c.CONTAINERS[case.container][0])]
            if found:
                failing.append(str(c.save_regression(case, found, args.regressions)))
                print(f"FAIL {case.name}: {found[0]}", flush=True)
    finally:
        shutil.rmtree(work_root, ignore_errors=True)
    doc = {"seed": args.seed, "cases": n, "tried": dict(sorted(tried.items())),
           "exits": dict(sorted(exits.items())), "failing": failing}
    print(json.dumps(doc, indent=2))
    if args.json:
        args.json.write_text(json.dumps(doc, indent=2) + "\n")
    return 1 if failing else 0


if __name__ == "__main__":
    sys.exit(main())
