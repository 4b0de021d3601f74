"""Checks that a screenshot of the Rerun viewer shows the knowledge components' colours.

    python palette_check.py SCREENSHOT.png BASELINE.png K...

For every component K given, its palette colour (sinks/rerun/src/palette.rs: Tableau 10,
component k gets colour k mod 10) must cover at least MIN_PIXELS more pixels (within TOLERANCE
per channel) in SCREENSHOT than in BASELINE, the same viewer before any data arrived: the
viewer's own interface uses some of these colours (its orange warnings), the data adds the
points and ellipsoids of each component. Prints the counts.
"""

import sys

import numpy as np
from PIL import Image

# The same table as sinks/rerun/src/palette.rs.
TABLEAU10 = [
    (78, 121, 167), (242, 142, 43), (225, 87, 89), (118, 183, 178), (89, 161, 79),
    (237, 201, 72), (176, 122, 161), (255, 157, 167), (156, 117, 95), (186, 176, 172),
]
TOLERANCE = 14
MIN_PIXELS = 20


def count(path: str, colour) -> int:
    rgb = np.asarray(Image.open(path).convert("RGB")).astype(np.int16)
    return int(np.all(np.abs(rgb - np.array(colour)) <= TOLERANCE, axis=-1).sum())


def main() -> int:
    shot, baseline, components = sys.argv[1], sys.argv[2], [int(k) for k in sys.argv[3:]]
    ok = bool(components)
    for k in components:
        colour = TABLEAU10[k % len(TABLEAU10)]
        n, n0 = count(shot, colour), count(baseline, colour)
        good = n - n0 >= MIN_PIXELS
        ok &= good
        print(f"component {k}: colour {colour}: {n} pixels ({n0} before the data) "
              f"{'ok' if good else 'MISSING'}")
    verdict = "every" if ok else "NOT every"
    print(f"{shot}: {verdict} colour of components {components} is on the view")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
