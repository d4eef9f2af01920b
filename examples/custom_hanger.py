"""Simulate garments dropped onto a hanger of your own, described in YAML.

    python examples/custom_hanger.py                    # drying_rack.yaml, 256 trials
    python examples/custom_hanger.py my_rack.yaml --n 1024

It prints the hang rate beside the paper-text hanger's and draws the depth images
and CoM heights (hangnet show's picture). --quick runs the tiny preset's
garment and time steps in the YAML's scene, in seconds.
"""

import argparse
from pathlib import Path

import hangnet

HERE = Path(__file__).parent


def main() -> None:
    args = parse_args()
    cfg = hangnet.load_config(args.config)
    if args.quick:  # the scene from the YAML, everything else from the tiny preset
        cfg = hangnet.preset("tiny").model_copy(update={"scene": cfg.scene})
    out = Path(args.out)
    dataset = out / f"{Path(args.config).stem}.zarr"
    summary = hangnet.generate(cfg, args.n, dataset, seed=0, workers=2)
    print(f"{Path(args.config).name}: hang rate {summary.hang_rate:.1%} of {summary.ok} trials "
          "(the paper-text hanger: 22 % of 1,000)")  # fmt: skip
    picture = hangnet.show(dataset, n=16, out=out / f"{Path(args.config).stem}.png")
    print(f"wrote {picture}")


def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config", nargs="?", default=HERE / "drying_rack.yaml", help="YAML/TOML")
    parser.add_argument("--n", type=int, default=256, help="trials to simulate")
    parser.add_argument("--quick", action="store_true", help="tiny preset's garment and steps")
    parser.add_argument("--out", default="example-run", help="folder for everything it writes")
    return parser.parse_args()


if __name__ == "__main__":
    main()
