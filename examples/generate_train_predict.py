"""Generate a dataset, train HANGnet_classify on it, and predict from depth images.

    python examples/generate_train_predict.py                 # the paper preset (the default)
    python examples/generate_train_predict.py --preset tiny --n 64 --epochs 1   # seconds

Everything it writes goes under --out; rerun it and finished work is reused
(generation and training both resume).
"""

import argparse
from pathlib import Path

import numpy as np

import hangnet


def main() -> None:
    args = parse_args()
    out = Path(args.out)
    dataset = out / f"{args.preset}-{args.n}.zarr"
    print(hangnet.generate(args.preset, args.n, dataset, seed=args.seed, workers=args.workers))
    print(hangnet.split(dataset, seed=0))
    model_dir = hangnet.train(dataset, "classification", out / "classify", epochs=args.epochs)

    # Predict on the test split's depth images, as a robot would on its camera's.
    ds = hangnet.open_dataset(dataset)
    test = ds.split_indices("test")[:8]
    depth_mm = ds.group["depth_mm"].get_orthogonal_selection((test, slice(None), slice(None)))
    p_floor = hangnet.load_model(model_dir).predict_mm(depth_mm)["p_floor"]
    for i, p, floor in zip(test, p_floor, ds["floor"][test]):
        truth = "floor" if floor else "hanged"
        print(f"sample {i:5d}: P(floor) {p:.2f}   simulated: {truth}")
    accuracy = np.mean((p_floor > 0.5) == ds["floor"][test])
    print(f"accuracy on these {len(test)}: {accuracy:.0%}")


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--preset", default="paper", help="paper (the default), paper-text, or tiny for a quick try"
    )
    parser.add_argument("--n", type=int, default=1024, help="trials to simulate")
    parser.add_argument("--epochs", type=int, default=3, help="training epochs")
    parser.add_argument("--seed", type=int, default=0, help="the dataset's seed")
    parser.add_argument("--workers", type=int, default=2, help="simulation processes")
    parser.add_argument("--out", default="example-run", help="folder for everything it writes")
    return parser.parse_args()


if __name__ == "__main__":
    main()
