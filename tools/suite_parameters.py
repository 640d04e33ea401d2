"""Parameter errors of `predicted` over a suite run's JSON per scenario: the median over the conditions of
each condition's mean RMS error (x_o', y_o', T') against raw paper Eq. 6's on the same runs, and the ratio
(issue 22's "squares <= 0.8 x raw Eq. 6").

    .venv/bin/python tools/suite_parameters.py suite.json
"""

from __future__ import annotations

import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path

KEYS = ("x_rms_m", "y_rms_m", "tread_rms_m")


def main() -> int:
    if len(sys.argv) != 2:
        print(__doc__.strip().splitlines()[-1].strip(), file=sys.stderr)
        return 2
    runs = json.loads(Path(sys.argv[1]).read_text(encoding="utf-8"))["runs"]
    errors: dict[tuple[str, str], dict[tuple[str, str], list[float]]] = defaultdict(lambda: defaultdict(list))
    for r in runs:
        if r["controller"] != "predicted" or not r.get("parameters"):
            continue
        c = r["condition"]
        for which in ("source", "eq6"):
            for key in KEYS:
                value = r["parameters"][which].get(key)
                if value is not None:
                    errors[c["name"], c["scenario"]][which, key].append(value)
    scenarios = sorted({s for _, s in errors})
    for subset in (*scenarios, None):
        rows = [e for (_, s), e in errors.items() if subset is None or s == subset]
        cells = []
        for key in KEYS:
            ours = statistics.median(statistics.fmean(e["source", key]) for e in rows)
            raw = statistics.median(statistics.fmean(e["eq6", key]) for e in rows)
            cells.append(f"{key[:-6]} {100 * ours:.2f} / {100 * raw:.2f} cm = {ours / raw:.2f}")
        print(f"{subset or 'all'} ({len(rows)} conditions): " + "; ".join(cells))
    return 0


if __name__ == "__main__":
    sys.exit(main())
