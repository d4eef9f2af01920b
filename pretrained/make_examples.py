"""Write pretrained/examples/: depth images of test trials the models never saw.

    python pretrained/make_examples.py DATASET MODEL_DIR [--out pretrained/examples]

(`--out pretrained/paper-text-examples` for the paper-text models.)

Takes the first test samples (by index) of each outcome that the model gets
right with some confidence (P(floor) below 0.2 or above 0.8), three of each,
and writes them as 16-bit PNGs in millimetres named `{hanged|floor}-{index}.png`.
They show the interface, not the accuracy: the metrics are in docs/models.md.
"""

import argparse
from pathlib import Path

import numpy as np

import hangnet
from hangnet.data.dataset import Dataset, split_indices
from hangnet.models.depth_input import write_png_mm

PER_OUTCOME = 3
CANDIDATES = 400  # test samples looked at, from the first


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("dataset")
    parser.add_argument("model")
    parser.add_argument("--out", default=Path(__file__).parent / "examples", type=Path)
    args = parser.parse_args()

    ds = Dataset(args.dataset)
    test = split_indices(ds, "test")[:CANDIDATES]
    depth = ds.group["depth_mm"].get_orthogonal_selection((test, slice(None)))
    p_floor = hangnet.load_model(args.model).predict_mm(depth)["p_floor"]
    floor = ds["floor"][test]
    args.out.mkdir(parents=True, exist_ok=True)
    for name, outcome, confident in (("hanged", 0, p_floor < 0.2), ("floor", 1, p_floor > 0.8)):
        for k in np.flatnonzero((floor == outcome) & confident)[:PER_OUTCOME]:
            write_png_mm(args.out / f"{name}-{test[k]}.png", depth[k])
            print(f"{name}-{test[k]}.png  P(floor) {p_floor[k]:.3f}")


if __name__ == "__main__":
    main()
