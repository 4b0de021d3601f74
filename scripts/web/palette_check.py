"""Checks that a screenshot of the Rerun viewer shows the knowledge components' colours.

    python palette_check.py SCREENSHOT.png K

The first K colours of Stellar's palette (sinks/rerun/src/palette.rs: Tableau 10, component k
gets colour k mod 10) must each cover at least MIN_PIXELS pixels within TOLERANCE per channel:
the points of component k are drawn in its colour. Prints every colour's count.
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


def main() -> int:
    path, k = sys.argv[1], int(sys.argv[2])
    rgb = np.asarray(Image.open(path).convert("RGB")).astype(np.int16)
    ok = True
    for i in range(min(k, len(TABLEAU10))):
        near = np.all(np.abs(rgb - np.array(TABLEAU10[i])) <= TOLERANCE, axis=-1)
        n = int(near.sum())
        good = n >= MIN_PIXELS
        ok &= good
        print(f"component {i}: colour {TABLEAU10[i]}: {n} pixels {'ok' if good else 'MISSING'}")
    print(f"{path}: {'every' if ok else 'NOT every'} component colour of K = {k} is on the view")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
