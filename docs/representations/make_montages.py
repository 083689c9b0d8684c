"""Draw docs/representations/*.png: every representation of simulated balls and beans on their CBW windows.

Run: ``python docs/representations/make_montages.py [samples per scene]`` (default 8).
"""

from __future__ import annotations

import sys
from pathlib import Path

from evsort.app.bench.representations import simulated_samples
from evsort.app.cli.render import REPRESENTATIONS, montage

HERE = Path(__file__).resolve().parent
#: scene -> (simulator scene, ROI, the paper's window T)
SCENES = {"balls": ("freefall", 60, 2500), "beans": ("conveyor", 90, 1500)}


def main(n: int = 8) -> None:
    for scene, (sim, roi, window_us) in SCENES.items():
        samples = simulated_samples(n, scene=sim, roi=roi, seed=3)
        for name in REPRESENTATIONS:
            out = HERE / f"{scene}_{name}.png"
            montage(samples, name, "cbw", out, window_us=window_us, curve=name == "reconstruction", seed=0,
                    columns=n, title=f"{scene}: {name}, CBW window of {window_us} us")
            print("wrote", out)
        out = HERE / f"{scene}_reconstruction_random.png"
        montage(samples, "reconstruction", "random", out, window_us=window_us, curve=False, seed=0, columns=n,
                title=f"{scene}: reconstruction, random window of {window_us} us (the paper's baseline)")
        print("wrote", out)


if __name__ == "__main__":
    main(*(int(a) for a in sys.argv[1:2]))
